"""Command-line interface: ``transplant <command> ...``, one command per workflow stage.

The Snakemake rules call these commands; each reads its inputs, runs one
stage of the package on a batch of frames (so the interpreter start-up is
paid once per job) and writes its outputs atomically. Settings arrive as a
JSON object (``--params``) holding the stage's section of the validated
config. Errors in the input end the command with exit status 2 and one
line that names the file or key and the fix.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from pathlib import Path

import numpy as np

from .progress import Progress

log = logging.getLogger("transplant")


def _settings(args, stage: str, *, drop: tuple[str, ...] = ()):
    """The stage's settings object (:mod:`transplant.settings`) from ``--params``; ``drop`` removes
    keys the workflow adds for the command but that are not the stage's settings."""
    from .settings import for_stage

    p = json.loads(args.params) if getattr(args, "params", None) else {}
    return for_stage(stage, {k: v for k, v in p.items() if k not in drop})


def _same_length(args, a: str, b: str) -> None:
    if len(getattr(args, a)) != len(getattr(args, b)):
        raise ValueError(f"--{a} has {len(getattr(args, a))} entries but --{b} has {len(getattr(args, b))}; give one per frame")


def _target(path: str, mirror: bool, asset=None):
    """The target mesh at ``path`` as the workflow computes on it: welded along its seams
    (:meth:`transplant.asset.Asset.mesh`; ``asset``: the file already read); with ``mirror``
    mirrored across its ``x = 0`` plane, faces reversed (outward normals kept)."""
    from .asset import read_asset
    from .io import Mesh

    m = (asset if asset is not None else read_asset(path, attributes=False)).mesh()
    return Mesh(m.V * _MIRROR, m.F[:, ::-1].copy()) if mirror else m


#: the mirror x -> -x of a mirrored target (config.split_mirror), as a row of factors
_MIRROR = np.array([-1.0, 1.0, 1.0])


def _write_metrics(path: str | None, rows: list[dict]) -> None:
    """Per-frame metrics as CSV, one row per frame, the columns in order of first appearance."""
    if not path:
        return
    import csv

    from .io import atomic_path

    columns = list(dict.fromkeys(k for row in rows for k in row))
    with atomic_path(path) as tmp, open(tmp, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=columns, lineterminator="\n")
        writer.writeheader()
        writer.writerows(rows)


# --- commands -------------------------------------------------------------------------


def cmd_demo_data(args) -> None:
    from .demo import write_demo_dataset

    s = _settings(args, "demo", drop=("reference_frame",))
    reference = json.loads(args.params).get("reference_frame", 0) if args.params else 0
    t = time.perf_counter()
    write_demo_dataset(args.out, settings=s, reference_frame=reference)
    log.info("demo data written to %s in %.2f s", args.out, time.perf_counter() - t)


def _points_with_normals(path: str, k: int):
    from .io import read_points
    from .pointcloud import scan_normals

    ps = read_points(path)
    return ps.points, scan_normals(ps.points, ps.normals, k=k, name=path)


def cmd_capture(args) -> None:
    """Bring one chunk of a capture's frames into the pipeline's frame: depth images fused, crop, unit and up axis applied."""
    from .capture import convert, load_cameras, read_depth_frame
    from .io import read_points, write_points

    p = json.loads(args.params) if args.params else {}
    frame_to = {"to_up_axis": p.pop("to_up_axis", "Y"), "meters_per_unit": p.pop("meters_per_unit", 1.0)}
    s = _settings(argparse.Namespace(params=json.dumps(p)), "capture")
    if args.depth_images:
        if not args.cameras or not args.frames:
            raise ValueError("--depth-images needs --cameras (the cameras JSON) and --frames (the frames to read)")
        cameras = load_cameras(args.cameras)
        sources = [f"{args.depth_images} (frame {f})" for f in args.frames]
        read = [lambda f=f: read_depth_frame(args.depth_images, f, cameras) for f in args.frames]
    else:
        if not args.scans:
            raise ValueError("give the frames' --scans, or --depth-images with --cameras")
        sources = list(args.scans)
        read = [lambda path=path: read_points(path) for path in args.scans]
    frames = args.frames or [Path(x).stem for x in args.scans]
    if not len(frames) == len(sources) == len(args.out):
        raise ValueError(f"{len(sources)} frames to read, {len(frames)} --frames and {len(args.out)} --out; give one of each per frame")
    rows, progress = [], Progress(len(frames), "capture")
    for frame, load, source, out in zip(frames, read, sources, args.out):
        t = time.perf_counter()
        ps = load()
        converted = convert(ps, settings=s, source=source, **frame_to)
        write_points(out, converted.points, converted.normals)
        dt = time.perf_counter() - t
        rows.append({"frame": frame, "n_read": len(ps.points), "n_points": len(converted.points), "seconds": dt})
        log.info("frame %s: %d points read from %s, %d kept, %.2f s", frame, len(ps.points), source, len(converted.points), dt)
        progress.step(frame)
    _write_metrics(args.metrics, rows)


def cmd_hrbf(args) -> None:
    from .hrbf import HRBF

    s = _settings(args, "hrbf")
    if args.mesh:
        from .mesh import vertex_normals

        m = _target(args.mesh, args.mirror)
        t = time.perf_counter()
        model = HRBF.fit(m.V, vertex_normals(m.V, m.F), settings=s, source=args.mesh)
        model.save(args.out[0])
        log.info("fitted HRBF to mesh %s (%d vertices) in %.2f s", args.mesh, len(m.V), time.perf_counter() - t)
        return
    _same_length(args, "scans", "out")
    frames = args.frames or [Path(s).stem for s in args.scans]
    # read and check every scan of the job first: a bad file fails the job
    # before anything is computed
    clouds = [_points_with_normals(scan, s.normals_k) for scan in args.scans]
    rows, progress = [], Progress(len(frames), "hrbf")
    for frame, (P, N), out, scan in zip(frames, clouds, args.out, args.scans):
        t = time.perf_counter()
        model = HRBF.fit(P, N, settings=s, source=scan)
        model.save(out)
        dt = time.perf_counter() - t
        rows.append({"frame": frame, "n_points": len(P), "seconds": dt, "inside_out": model.inside_out})
        log.info("frame %s: %d points, HRBF fitted in %.2f s", frame, len(P), dt)
        progress.step(frame)
    _write_metrics(args.metrics, rows)


def cmd_template(args) -> None:
    from .io import write_mesh

    s = _settings(args, "template")
    if args.given:
        from .template import load_template

        m = load_template(args.given)
        log.info("using the given template %s (%d vertices)", args.given, len(m.V))
    else:
        from .template import build_template

        from .settings import HrbfSettings

        P, N = _points_with_normals(args.scan, args.normals_k or HrbfSettings().normals_k)
        t = time.perf_counter()
        m = build_template(P, N, settings=s)
        log.info("template reconstructed from %s: %d vertices, %d faces in %.2f s", args.scan, len(m.V), len(m.F), time.perf_counter() - t)
    write_mesh(args.out, m.V, m.F)


def cmd_track(args) -> None:
    from .hrbf import HRBF
    from .io import read_mesh, write_mesh
    from .tracking import Tracker

    _same_length(args, "hrbf", "out")
    template = read_mesh(args.template)
    V = template.V
    if args.init:
        init = read_mesh(args.init)
        if init.V.shape != V.shape or not np.array_equal(init.F, template.F):
            raise ValueError(f"tracked frame {args.init} does not have the template's connectivity; delete it and rerun the tracking")
        V = init.V
    V_before = None
    if args.before:
        if not args.init:
            raise ValueError("--before (the frame tracked before --init) needs --init")
        before = read_mesh(args.before)
        if before.V.shape != V.shape or not np.array_equal(before.F, template.F):
            raise ValueError(f"tracked frame {args.before} does not have the template's connectivity; delete it and rerun the tracking")
        V_before = before.V
    tracker = Tracker(template.V, template.F, settings=_settings(args, "track"))
    if args.resume:
        if not args.init:
            raise ValueError("--resume (the tracking state of the frames up to --init) needs --init")
        tracker.resume_from(args.resume)
    frames = args.frames or [Path(h).stem for h in args.hrbf]
    sdfs = [HRBF.load(path) for path in args.hrbf]  # fail early on a corrupt fit
    rows, progress = [], Progress(len(frames), "track")
    for frame, sdf, out in zip(frames, sdfs, args.out):
        t = time.perf_counter()
        r = tracker.step(sdf, V, V_before)
        V, V_before = r.V, None  # later frames: the tracker's own history
        write_mesh(out, V, template.F)
        dt = time.perf_counter() - t
        rows.append({
            "frame": frame, "iterations": r.iterations, "rms": r.rms, "pruned_distance": r.pruned_distance,
            "pruned_angle": r.pruned_angle, "predicted": r.predicted, "coarse_steps": r.coarse_steps,
            "coarse_retried": r.coarse_retried, "energy": r.energies[-1], "holes": r.pruned_distance / tracker.n,
            "residual": r.residual, "residual_ratio": r.residual_ratio, "uncovered": r.uncovered, "repaired": r.repaired, "check_ok": r.check_ok,
            "check_reason": r.check_reason, "seconds": dt,
        })
        log.info("frame %s: %d iterations, rms %.3g, pruned %d (distance) %d (angle), %.3f s%s",
                 frame, r.iterations, r.rms, r.pruned_distance, r.pruned_angle, dt,
                 "" if r.check_ok else f"; FAILED its check ({r.check_reason})")
        progress.step(frame)
    _write_metrics(args.metrics, rows)
    if args.state:
        tracker.save_state(args.state)
    failed = [row["frame"] for row in rows if not row["check_ok"]]
    if failed:
        log.warning("%d of %d frames failed the tracking check (%s): listed in Table 1; see the README's "
                    "troubleshooting for a lost frame", len(failed), len(rows), ", ".join(failed[:10]) + (" ..." if len(failed) > 10 else ""))


def cmd_register(args) -> None:
    from .hrbf import HRBF
    from .io import atomic_path, read_mesh, write_mesh
    from .register import register

    from .config import check_transform

    s = _settings(args, "register", drop=("target_transform", "landmarks"))
    transform = json.loads(args.params).get("target_transform") if args.params else None
    landmarks = json.loads(args.params).get("landmarks") if args.params else None
    if transform is not None:
        T = check_transform(transform, "target_transform")
        if np.linalg.det(T[:3, :3]) < 0:
            raise ValueError(
                "target_transform reflects (its determinant is negative); give T @ diag(-1, 1, 1, 1) with --mirror, "
                "as the workflow does for a mirrored target (transplant.config.split_mirror)"
            )
        # the config gives target -> source; the registration wants source -> target
        transform = np.linalg.inv(T)
    src = read_mesh(args.source)
    tgt = _target(args.target, args.mirror)
    sdf = HRBF.load(args.target_hrbf)
    if landmarks and args.mirror:
        # the target is read mirrored (x -> -x): so are its landmark points (indices stay)
        landmarks = [[a, b if isinstance(b, int) else (np.asarray(b, dtype=np.float64) * _MIRROR).tolist()] for a, b in landmarks]
    r = register(src.V, src.F, tgt.V, tgt.F, target_sdf=sdf, transform=transform, landmarks=landmarks, settings=s)
    write_mesh(args.out, r.V, src.F)
    if args.metrics:
        with atomic_path(args.metrics) as tmp, open(tmp, "w") as fh:
            json.dump(_jsonable(r.metrics), fh, indent=2)
    if args.frame:  # the state the retargeting takes over: the frame the animation is placed in
        with atomic_path(args.frame) as tmp, open(tmp, "w") as fh:
            json.dump({"transform": _jsonable(r.metrics["prealign"]["transform"])}, fh, indent=2)
    log.info("registered %s onto %s: %s", args.source, args.target, json.dumps(_jsonable(r.metrics))[:2000])


def _jsonable(obj):
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def _registration_frame(path: str) -> np.ndarray:
    """The source -> target similarity of a registration (its frame JSON, written by ``register --frame``)."""
    try:
        with open(path) as fh:
            T = json.load(fh)["transform"]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ValueError(f"registration frame {path} holds no pre-alignment ('transform': 4x4): {exc}; rerun the registration") from None
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4) or not np.isfinite(T).all():
        raise ValueError(f"registration frame {path}: transform is not a finite 4x4 matrix; rerun the registration")
    return T


def cmd_retarget(args) -> None:
    from .deformation_transfer import DeformationTransfer
    from .io import read_mesh, write_mesh

    _same_length(args, "input", "out")
    s = _settings(args, "retarget")
    ref = read_mesh(args.reference)
    reg = read_mesh(args.registered)
    if reg.V.shape != ref.V.shape:
        raise ValueError(f"registered mesh {args.registered} does not have the reference frame's {len(ref.V)} vertices; rerun the registration")
    frame = _registration_frame(args.frame) if args.frame else None
    t = time.perf_counter()
    dt_solver = DeformationTransfer(ref.V, ref.F, reg.V, frame=frame, settings=s)
    log.info("deformation transfer set up in %.3f s", time.perf_counter() - t)
    frames = args.frames or [Path(f).stem for f in args.input]
    rows, progress = [], Progress(len(frames), "retarget")
    for frame, src, out in zip(frames, args.input, args.out):
        t = time.perf_counter()
        m = read_mesh(src)
        if m.V.shape != ref.V.shape or not np.array_equal(m.F, ref.F):
            raise ValueError(
                f"frame {src} has {len(m.V)} vertices / {len(m.F)} faces or other connectivity than the reference "
                f"frame {args.reference} ({len(ref.V)} / {len(ref.F)}); an animation needs the same connectivity in every frame"
            )
        V = dt_solver.transfer(m.V)
        write_mesh(out, V, ref.F)
        rows.append({"frame": frame, "seconds": time.perf_counter() - t})
        progress.step(frame)
    _write_metrics(args.metrics, rows)


def cmd_bind(args) -> None:
    from .binding import bind
    from .io import read_mesh

    reg = read_mesh(args.registered)
    tgt = _target(args.target, args.mirror)
    # with the target's faces: only where target and M_R correspond (distance, normals, neighbours)
    b = bind(reg.V, reg.F, tgt.V, tgt.F)
    b.save(args.out)
    log.info("bound %d of %d target vertices to %s", len(b.vertices), len(tgt.V), args.registered)


def cmd_transfer_setup(args) -> None:
    from .binding import Binding
    from .transfer import TransferSetUp

    tgt = _target(args.target, args.mirror)
    binding = Binding.load(args.binding)
    t = time.perf_counter()
    setup = TransferSetUp.compute(tgt.V, tgt.F, binding)
    setup.save(args.out)
    log.info("transfer set up for %d target vertices (%d driving) in %.3f s", len(tgt.V), len(binding.vertices),
             time.perf_counter() - t)


def cmd_transplant(args) -> None:
    from .binding import Binding
    from .io import load_trimesh, read_mesh, read_ply_mesh
    from .transfer import TargetTransfer, TransferSetUp, write_like

    from .asset import read_asset

    _same_length(args, "input", "out")
    asset = read_asset(args.target, attributes=False)  # the file's layout and its weld
    tgt = _target(args.target, args.mirror, asset)
    # the package's own PLY layout keeps every vertex property without trimesh; other files need it
    own = read_ply_mesh(args.target) if all(Path(f).suffix.lower() == ".ply" for f in [args.target, *args.out]) else None
    template = own if own is not None else load_trimesh(args.target)
    reg = read_mesh(args.registered)
    binding = Binding.load(args.binding)
    t = time.perf_counter()
    # the target's set-up (the factorised system) is made once per target by `transplant transfer-setup`
    setup = TransferSetUp.load(args.setup) if args.setup else None
    solver = TargetTransfer(tgt.V, tgt.F, binding, reg.V, setup=setup, settings=_settings(args, "transplant"))
    log.info("transfer set up in %.3f s (%s)", time.perf_counter() - t, f"read from {args.setup}" if args.setup else "computed")
    frames = args.frames or [Path(f).stem for f in args.input]
    rows, V, progress = [], None, Progress(len(frames), "transplant")
    for frame, src, out in zip(frames, args.input, args.out):
        t = time.perf_counter()
        m = read_mesh(src)
        r = solver.frame(m.V, V_init=V)
        V = r.V
        # back in the file's own layout: both sides of a seam get the welded vertex's position
        write_like(out, template, asset.unweld(V * _MIRROR if args.mirror else V))
        rows.append({"frame": frame, "iterations": r.iterations, "seconds": time.perf_counter() - t})
        progress.step(frame)
    _write_metrics(args.metrics, rows)


def cmd_evaluate(args) -> None:
    from .evaluate import evaluate_demo
    from .io import atomic_path

    per_frame, summary = evaluate_demo(
        args.results, args.truth, args.frames, args.reference,
        track_files=args.track_files, transplant_files=args.transplant_files, registered=args.registered,
        target_dir=args.target_truth,
    )
    with atomic_path(args.out_csv) as tmp:
        per_frame.to_csv(tmp, index=False)
    with atomic_path(args.out_json) as tmp, open(tmp, "w") as fh:
        json.dump(summary, fh, indent=2)
    log.info("accuracy against ground truth: %s", json.dumps(summary))


def _report_columns(args) -> dict:
    """``{target: {mesh, benchmarks, metrics, accuracy}}`` from ``--columns`` (or the single-target arguments)."""
    if not args.columns:
        return {None: {"mesh": args.target, "benchmarks": None, "metrics": None, "accuracy": args.accuracy}}
    try:
        cols = json.loads(args.columns)
    except ValueError as exc:
        raise ValueError(f"--columns is not JSON ({exc}); give {{target: {{mesh, benchmarks, metrics, accuracy}}}}") from None
    if not isinstance(cols, dict) or not cols or not all(isinstance(c, dict) and "mesh" in c for c in cols.values()):
        raise ValueError("--columns must map every target name to an object with at least 'mesh' (and its 'benchmarks', 'metrics', 'accuracy')")
    return cols


def cmd_report(args) -> None:
    from .io import atomic_path, read_mesh
    from .report import accuracy_markdown, dataset_column, frame_timings, read_benchmarks, table1, to_markdown

    results = Path(args.results or f"results/{args.dataset}")
    # the workflow passes exactly its current jobs' files; without them the folders are read
    bench = args.benchmarks or [str(Path(f"benchmarks/{args.dataset}"))]
    bench = bench if len(bench) > 1 or Path(bench[0]).suffix == ".tsv" else bench[0]
    n_src = len(read_mesh(args.source_mesh).V) if args.source_mesh and Path(args.source_mesh).exists() else None
    cols = _report_columns(args)
    several = len(cols) > 1
    columns, accuracy, metrics_of = {}, {}, {}
    if None not in cols:
        shared = list(bench) if isinstance(bench, list) else []
        every = shared + [f for c in cols.values() for f in c.get("benchmarks", [])]
    for target, c in cols.items():
        name = args.dataset if not several else f"{args.dataset}/{target}"
        mesh = c["mesh"]
        n_tgt = len(read_mesh(mesh).V) if mesh and Path(mesh).exists() else None
        if target is None:
            b, m, totals = bench, args.metrics, None
        else:
            b = shared + list(c.get("benchmarks", []))
            m = list(args.metrics or []) + list(c.get("metrics", []))
            totals = every
        columns[name] = dataset_column(results, b, kind=args.kind, n_vert_source=n_src, n_vert_target=n_tgt,
                                       metrics_files=m, n_frames=args.n_frames, totals_from=totals)
        metrics_of[target] = m
        if c.get("accuracy") and Path(c["accuracy"]).exists():
            accuracy[name] = json.loads(Path(c["accuracy"]).read_text())
    display, numeric = table1(columns)
    out = Path(args.out_dir or results / "report")
    text = to_markdown(display, f"Table 1: {args.dataset}", shared_note=several)
    for name, summary in accuracy.items():
        text += accuracy_markdown(summary, name if several else None)
    if args.warning:
        text += "\n## Warnings\n\n" + "".join(f"- {w}\n" for w in args.warning)
    with atomic_path(args.out_md or out / "table1.md") as tmp:
        Path(tmp).write_text(text)
    table = display.copy()
    for name in columns:
        table[f"{name} [s]"] = numeric[name]
    with atomic_path(args.out_csv or out / "table1.csv") as tmp:
        table.to_csv(tmp)
    with atomic_path(args.out_frames or out / "frame_timings.csv") as tmp:
        timings = None
        for target, m in metrics_of.items():
            df = frame_timings(results, metrics_files=m)
            if several and target is not None:
                # the reconstruction's columns once, each target's under its name
                df = df.rename(columns={c: f"{c}[{target}]" for c in ("t_retarget", "t_transplant") if c in df})
            timings = df if timings is None else timings.merge(df.drop(columns=[c for c in ("t_hrbf", "t_track") if c in df]), on="frame", how="outer")
        timings.to_csv(tmp, index=False)
    print(text)


def _load_spec(text: str) -> dict:
    try:
        spec = json.loads(text)
    except ValueError as exc:
        raise ValueError(f"--spec is not JSON ({exc}); the workflow's report_figures rule writes it") from None
    missing = [k for k in ("frames", "source", "targets") if k not in spec]
    if missing:
        raise ValueError(f"--spec has no {', '.join(map(repr, missing))}; give frames, source ({{frame: mesh}}) and targets")
    return spec


def self_contained(page: str | Path, out: str | Path) -> Path:
    """Write ``page`` as one file: its local scripts inlined and its images as data URIs.

    Snakemake's HTML report embeds single files only; the viewer directory
    (page, ``models.js``, ``vendor/``) and the picture page (page and PNGs)
    become one HTML file each this way. Links stay as they are.
    """
    import base64
    import re

    from .io import atomic_path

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


def cmd_report_figures(args) -> None:
    """The report's pictures: strips, per-frame plots, the side-by-side viewer and the captioned page."""
    from .gallery import write_gallery
    from .io import atomic_path, read_mesh
    from .plots import worst_checked_frame, write_plots
    from .render import Row, render_scan_distance, render_strip
    from .viewer import Model, find_three, write_viewer

    spec = _load_spec(args.spec)
    frames = spec["frames"]
    figures = Path(args.figures)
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
    viewer = Path(args.viewer)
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
        import html

        viewer.mkdir(parents=True, exist_ok=True)
        with atomic_path(viewer / "index.html") as tmp:
            Path(tmp).write_text(f"<!doctype html><p>No viewer: {html.escape(missing)}.</p>\n")
        log.warning("no viewer page: %s", missing)
    write_gallery(args.gallery, images, links, title=f"transplant report: {spec.get('dataset', '')}")
    if args.viewer_page:
        self_contained(viewer / "index.html", args.viewer_page)
    if args.gallery_page:
        self_contained(args.gallery, args.gallery_page)
    log.info("report pictures: %d images, gallery %s", len(images), args.gallery)


def cmd_check_config(args) -> None:
    """Read config files as the workflow does and check them with their inputs; print what they resolve to."""
    from . import config as tconfig
    from . import configfile

    root = Path(__file__).resolve().parents[2]
    user = configfile.user_config(args.configfile)
    merged = tconfig.with_defaults(configfile.load_file(root / "config" / "config.yaml"), user)
    _, datasets = tconfig.load(merged, root / "workflow" / "schemas" / "config.schema.yaml", check_files=not args.no_files)
    for name, d in datasets.items():
        print(f"dataset {name}: {d.kind}, {len(d.frames)} frames ({d.frames[0]} .. {d.frames[-1]}), reference {d.reference}, "
              f"targets {', '.join(d.targets)}")
        for warning in d.warnings:
            print(f"warning: {warning}")


def _set_threads(n: int) -> None:
    """Threads of the compiled kernels; a command that never loads numba (e.g. ``retarget``) does not import it."""
    from ._threads import request

    request(n)


# --- parser ---------------------------------------------------------------------------

MIRROR_HELP = ("the target is mirrored: use it mirrored across its x = 0 plane (faces reversed), as the workflow does "
               "for a target_transform with a negative determinant")



def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="transplant", description=__doc__.split("\n")[0])
    ap.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = ap.add_subparsers(dest="command", required=True)

    def add(name, func, help):
        p = sub.add_parser(name, help=help)
        p.set_defaults(func=func)
        p.add_argument("--params", default=None, help="stage settings as a JSON object")
        p.add_argument("--log", default=None, help="also write the log to this file")
        p.add_argument(
            "--threads", type=int, default=None,
            help="threads of the compiled HRBF kernel (default: every core)",
        )
        return p

    p = add("demo-data", cmd_demo_data, "generate the synthetic demo data with ground truth")
    p.add_argument("--out", required=True)

    p = add("capture", cmd_capture, "bring a capture's frames into the pipeline's frame (depth images fused; crop, unit, up axis)")
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--scans", nargs="+", action="extend", help="scan files, one per frame")
    g.add_argument("--depth-images", help="depth images' path pattern with {camera} and {frame}")
    p.add_argument("--cameras", help="the depth capture's cameras JSON (with --depth-images)")
    p.add_argument("--frames", nargs="+", action="extend")
    p.add_argument("--out", nargs="+", action="extend", required=True)
    p.add_argument("--metrics")

    p = add("hrbf", cmd_hrbf, "fit the HRBF signed distance to scans (or to a mesh)")
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--scans", nargs="+", action="extend")
    g.add_argument("--mesh")
    p.add_argument("--mirror", action="store_true", help=MIRROR_HELP)
    p.add_argument("--out", nargs="+", action="extend", required=True)
    p.add_argument("--frames", nargs="+", action="extend")
    p.add_argument("--metrics")

    p = add("template", cmd_template, "reconstruct (or validate) the template mesh")
    p.add_argument("--scan", required=True)
    p.add_argument("--given")
    p.add_argument("--normals-k", type=int, help="neighbours for the normals of a scan without them (default: hrbf.normals_k's)")
    p.add_argument("--out", required=True)

    p = add("track", cmd_track, "track the template through frames (paper Sec. 2)")
    p.add_argument("--template", required=True)
    p.add_argument("--hrbf", nargs="+", action="extend", required=True)
    p.add_argument("--init", help="the tracked previous frame (default: the template)")
    p.add_argument("--before", help="the frame tracked before --init: the first frame is then predicted from the two")
    p.add_argument("--resume", help="the tracking state (JSON, --state of the job before) of the frames up to --init: the run continues from it")
    p.add_argument("--state", help="write the tracking state after the last frame here (JSON), for the next job to --resume")
    p.add_argument("--out", nargs="+", action="extend", required=True)
    p.add_argument("--frames", nargs="+", action="extend")
    p.add_argument("--metrics")

    p = add("register", cmd_register, "register the reference frame onto the target (paper Sec. 3)")
    p.add_argument("--source", required=True)
    p.add_argument("--target", required=True)
    p.add_argument("--target-hrbf", required=True)
    p.add_argument("--mirror", action="store_true", help=MIRROR_HELP)
    p.add_argument("--out", required=True)
    p.add_argument("--metrics")
    p.add_argument("--frame", help="write the registration's frame (its source -> target pre-alignment, JSON) here, for retarget --frame")

    p = add("retarget", cmd_retarget, "deformation transfer onto the registered reference (paper Sec. 4.1)")
    p.add_argument("--reference", required=True)
    p.add_argument("--registered", required=True)
    p.add_argument(
        "--frame",
        help="the registration's frame JSON (register --frame): its source -> target pre-alignment places the animation "
        "in the target's frame (default: a similarity fitted to the registered mesh)",
    )
    p.add_argument("--input", nargs="+", action="extend", required=True)
    p.add_argument("--out", nargs="+", action="extend", required=True)
    p.add_argument("--frames", nargs="+", action="extend")
    p.add_argument("--metrics")

    p = add("bind", cmd_bind, "bind the target mesh to the registered reference (paper Sec. 4.2)")
    p.add_argument("--registered", required=True)
    p.add_argument("--target", required=True)
    p.add_argument("--mirror", action="store_true", help=MIRROR_HELP)
    p.add_argument("--out", required=True)

    p = add("transfer-setup", cmd_transfer_setup,
            "precompute the transfer's system for a target and its binding, once for every transplant job (paper Sec. 4.2)")
    p.add_argument("--target", required=True)
    p.add_argument("--mirror", action="store_true", help=MIRROR_HELP)
    p.add_argument("--binding", required=True)
    p.add_argument("--out", required=True, help="the set-up file (.npz) to write")

    p = add("transplant", cmd_transplant, "transfer retargeted frames onto the target mesh (paper Sec. 4.2)")
    p.add_argument("--target", required=True)
    p.add_argument("--mirror", action="store_true", help=MIRROR_HELP + "; the transplanted frames are mirrored back")
    p.add_argument("--binding", required=True)
    p.add_argument("--setup", help="the target's set-up file from transfer-setup (default: computed by this job)")
    p.add_argument("--registered", required=True)
    p.add_argument("--input", nargs="+", action="extend", required=True)
    p.add_argument("--out", nargs="+", action="extend", required=True)
    p.add_argument("--frames", nargs="+", action="extend")
    p.add_argument("--metrics")

    p = add("evaluate", cmd_evaluate, "accuracy of a run against ground truth (demo data)")
    p.add_argument("--results", default=".", help="results/{dataset} (where files not given below are looked for)")
    p.add_argument("--track-files", nargs="+", action="extend", help="tracked frames, one per --frames entry")
    p.add_argument("--transplant-files", nargs="+", action="extend", help="transplanted frames, one per --frames entry")
    p.add_argument("--registered", help="the registered reference mesh")
    p.add_argument("--truth", required=True, help="the demo data directory")
    p.add_argument("--target-truth", help="the target's ground truth directory (target.ply, target_truth/, correspondence.ply; default: --truth)")
    p.add_argument("--frames", nargs="+", action="extend", required=True)
    p.add_argument("--reference", required=True)
    p.add_argument("--out-csv", required=True)
    p.add_argument("--out-json", required=True)

    p = add("report-figures", cmd_report_figures, "the report's strips, plots, viewer page and captioned picture page")
    p.add_argument("--spec", required=True, help="JSON: dataset, frames (shown), scans/source ({frame: file}), source_label, "
                   "template, metrics (dir), source_glb, fps, up_axis, targets ({name: {frames, truth, metrics, glb}})")
    p.add_argument("--figures", required=True, help="directory of the strips and plots")
    p.add_argument("--viewer", required=True, help="directory of the viewer page")
    p.add_argument("--gallery", required=True, help="the captioned picture page (HTML)")
    p.add_argument("--viewer-page", help="also write the viewer as one self-contained HTML file (for Snakemake's report)")
    p.add_argument("--gallery-page", help="also write the picture page as one self-contained HTML file")

    p = add("check-config", cmd_check_config, "check config files as the workflow reads them (with YAML line numbers)")
    p.add_argument("configfile", nargs="+", help="the files given to snakemake's --configfile, in order")
    p.add_argument("--no-files", action="store_true", help="check the config only, not the input files it names")

    # listed for --help only: main() hands `transplant export ...` to transplant.export's own parser
    sub.add_parser("export", add_help=False, help="write a mesh animation as OBJ + PC2/MDD, USD and glTF (see transplant export --help)")
    sub.add_parser("run", add_help=False, help="the whole pipeline on SCANS and TARGET into a folder, with a progress bar (see transplant run --help)")

    p = add("report", cmd_report, "write Table 1 from benchmarks and metrics")
    p.add_argument("--accuracy", help="accuracy summary JSON to append (demo data; single target)")
    p.add_argument("--dataset", required=True)
    p.add_argument(
        "--columns",
        help="one Table 1 column per target, as JSON {target: {mesh, benchmarks: [TSV...], metrics: [CSV...], accuracy: JSON}}: "
        "that target's files; --benchmarks and --metrics then give the reconstruction's, shared by every column",
    )
    p.add_argument("--kind", default="scans", choices=["scans", "animation", "demo"])
    p.add_argument("--target", help="the target mesh (single target, without --columns)")
    p.add_argument("--source-mesh")
    p.add_argument("--results")
    p.add_argument("--benchmarks", nargs="+", action="extend", help="benchmark TSVs (default: every one below benchmarks/{dataset})")
    p.add_argument("--metrics", nargs="+", action="extend", help="per-frame metrics CSVs (default: every one below results/{dataset}/metrics)")
    p.add_argument("--n-frames", type=int, help="number of frames (default: the tracked frames found)")
    p.add_argument("--warning", action="append", default=[], help="a warning to list in the report (repeatable)")
    p.add_argument("--out-dir", help="write table1.md, table1.csv and frame_timings.csv here (default: results/{dataset}/report)")
    p.add_argument("--out-md")
    p.add_argument("--out-csv")
    p.add_argument("--out-frames")
    return ap


def main(argv: list[str] | None = None) -> int:
    from ._modcli import call, configure_logging

    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["export"]:  # the export module's own command line (transplant export --help)
        from .export import main as export_main

        return export_main(argv[1:], prog="transplant export")
    if argv[:1] == ["run"]:  # the whole pipeline in one command (transplant run --help)
        from .run import main as run_main

        return run_main(argv[1:])
    args = build_parser().parse_args(argv)
    configure_logging(args.log, args.verbose)

    def stage(a) -> None:
        if a.threads is not None:
            _set_threads(a.threads)
        a.func(a)

    return call(args.command, stage, args)

if __name__ == "__main__":
    sys.exit(main())
