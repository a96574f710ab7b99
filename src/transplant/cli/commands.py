"""Command-line interface: ``transplant <command> ...``, every command a user or a rule runs.

The Snakemake rules call one command per workflow stage; each reads its
inputs, runs one stage of the package on a batch of frames (so the
interpreter start-up is paid once per job) and writes its outputs
atomically. Settings arrive as a JSON object (``--params``) holding the
stage's section of the validated config. The other commands run the whole
pipeline (``run``), check a config (``check-config``) and write single
pieces by hand (``export``, ``render``, ``plots``, ``viewer``,
``gallery``). Each command is a few lines over the module that does the
work; :func:`_commands` is the table the parser is built from. Errors in
the input end the command with exit status 2 and one line that names the
file or key and the fix (3: a failed computation, 4: a file that cannot be
read or written).
"""

from __future__ import annotations

import argparse
import dataclasses
import errno
import json
import logging
import os
import sys
import time
from pathlib import Path
from typing import Callable, NamedTuple

import numpy as np

from .._util.progress import Progress

log = logging.getLogger("transplant")


def _settings(args, stage: str, *, drop: tuple[str, ...] = ()):
    """The stage's settings object (:mod:`transplant.settings`) from ``--params``; ``drop`` removes
    keys the workflow adds for the command but that are not the stage's settings."""
    from ..settings import for_stage

    p = json.loads(args.params) if getattr(args, "params", None) else {}
    return for_stage(stage, {k: v for k, v in p.items() if k not in drop})


def _same_length(args, a: str, b: str) -> None:
    if len(getattr(args, a)) != len(getattr(args, b)):
        raise ValueError(f"--{a} has {len(getattr(args, a))} entries but --{b} has {len(getattr(args, b))}; give one per frame")


def _target(path: str, mirror: bool, asset=None):
    """The target mesh at ``path`` as the workflow computes on it: welded along its seams
    (:meth:`transplant.io.asset.Asset.mesh`; ``asset``: the file already read); with ``mirror``
    mirrored across its ``x = 0`` plane, faces reversed (outward normals kept)."""
    from ..io.asset import read_asset
    from ..io.meshio import Mesh

    m = (asset if asset is not None else read_asset(path, attributes=False)).mesh()
    return Mesh(m.V * _MIRROR, m.F[:, ::-1].copy()) if mirror else m


#: the mirror x -> -x of a mirrored target (config.split_mirror), as a row of factors
_MIRROR = np.array([-1.0, 1.0, 1.0])


def _write_metrics(path: str | None, rows: list[dict]) -> None:
    """Per-frame metrics as CSV, one row per frame, the columns in order of first appearance."""
    if not path:
        return
    import csv

    from ..io.meshio import atomic_path

    columns = list(dict.fromkeys(k for row in rows for k in row))
    with atomic_path(path) as tmp, open(tmp, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=columns, lineterminator="\n")
        writer.writeheader()
        writer.writerows(rows)


# --- commands -------------------------------------------------------------------------


def cmd_demo_data(args) -> None:
    from ..demo.animation import write_demo_dataset

    s = _settings(args, "demo", drop=("reference_frame",))
    reference = json.loads(args.params).get("reference_frame", 0) if args.params else 0
    t = time.perf_counter()
    write_demo_dataset(args.out, settings=s, reference_frame=reference)
    log.info("demo data written to %s in %.2f s", args.out, time.perf_counter() - t)


def _points_with_normals(path: str, k: int):
    from ..io.meshio import read_points
    from ..geometry.pointcloud import scan_normals

    ps = read_points(path)
    return ps.points, scan_normals(ps.points, ps.normals, k=k, name=path)


def cmd_capture(args) -> None:
    """Bring one chunk of a capture's frames into the pipeline's frame: depth images fused, crop, unit and up axis applied."""
    from ..io.capture import convert, load_cameras, read_depth_frame
    from ..io.meshio import read_points, write_points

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
    from ..implicit.hrbf import HRBF

    s = _settings(args, "hrbf")
    if args.mesh:
        from ..geometry.mesh import vertex_normals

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
    from ..io.meshio import write_mesh

    s = _settings(args, "template")
    if args.given:
        from ..tracking.template import load_template

        m = load_template(args.given)
        log.info("using the given template %s (%d vertices)", args.given, len(m.V))
    else:
        from ..tracking.template import build_template

        from ..settings import HrbfSettings

        P, N = _points_with_normals(args.scan, args.normals_k or HrbfSettings().normals_k)
        t = time.perf_counter()
        m = build_template(P, N, settings=s)
        log.info("template reconstructed from %s: %d vertices, %d faces in %.2f s", args.scan, len(m.V), len(m.F), time.perf_counter() - t)
    write_mesh(args.out, m.V, m.F)


def _tracked_frame(path: str, template) -> np.ndarray:
    """The vertices (n, 3) of the tracked frame at ``path``, checked to be a pose of ``template``."""
    from ..io.meshio import read_mesh
    from ..geometry.mesh import same_connectivity

    m = read_mesh(path)
    if not same_connectivity(m.V, m.F, template.V, template.F):
        raise ValueError(f"tracked frame {path} does not have the template's connectivity; delete it and rerun the tracking")
    return m.V


def cmd_track(args) -> None:
    from ..implicit.hrbf import HRBF
    from ..io.meshio import read_mesh, write_mesh
    from ..tracking import Tracker

    _same_length(args, "hrbf", "out")
    template = read_mesh(args.template)
    V = template.V
    if args.init:
        V = _tracked_frame(args.init, template)
    V_before = None
    if args.before:
        if not args.init:
            raise ValueError("--before (the frame tracked before --init) needs --init")
        V_before = _tracked_frame(args.before, template)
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
    from ..implicit.hrbf import HRBF
    from ..io.meshio import atomic_path, read_mesh, write_mesh
    from ..registration.register import register

    from .config import check_transform

    s = _settings(args, "register", drop=("target_transform", "landmarks"))
    transform = json.loads(args.params).get("target_transform") if args.params else None
    landmarks = json.loads(args.params).get("landmarks") if args.params else None
    if transform is not None:
        T = check_transform(transform, "target_transform")
        if np.linalg.det(T[:3, :3]) < 0:
            raise ValueError(
                "target_transform reflects (its determinant is negative); give T @ diag(-1, 1, 1, 1) with --mirror, "
                "as the workflow does for a mirrored target (transplant.cli.config.split_mirror)"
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
    from ..transfer.retarget import DeformationTransfer
    from ..io.meshio import read_mesh, write_mesh
    from ..geometry.mesh import same_connectivity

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
        if not same_connectivity(m.V, m.F, ref.V, ref.F):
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
    from ..transfer.binding import bind
    from ..io.meshio import read_mesh

    reg = read_mesh(args.registered)
    tgt = _target(args.target, args.mirror)
    # with the target's faces: only where target and M_R correspond (distance, normals, neighbours)
    b = bind(reg.V, reg.F, tgt.V, tgt.F)
    b.save(args.out)
    log.info("bound %d of %d target vertices to %s", len(b.vertices), len(tgt.V), args.registered)


def cmd_transfer_setup(args) -> None:
    from ..transfer.binding import Binding
    from ..transfer.target import TransferSetUp

    tgt = _target(args.target, args.mirror)
    binding = Binding.load(args.binding)
    t = time.perf_counter()
    setup = TransferSetUp.compute(tgt.V, tgt.F, binding)
    setup.save(args.out)
    log.info("transfer set up for %d target vertices (%d driving) in %.3f s", len(tgt.V), len(binding.vertices),
             time.perf_counter() - t)


def cmd_transplant(args) -> None:
    from ..transfer.binding import Binding
    from ..io.meshio import load_trimesh, read_mesh, read_ply_mesh
    from ..transfer.target import TargetTransfer, TransferSetUp, write_like

    from ..io.asset import read_asset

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
    from ..report.evaluate import evaluate_demo
    from ..io.meshio import atomic_path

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
    from ..report.table import write_table1

    print(write_table1(args.dataset, _report_columns(args), results=args.results, benchmarks=args.benchmarks, metrics=args.metrics,
                       kind=args.kind, source_mesh=args.source_mesh, n_frames=args.n_frames, warnings=args.warning,
                       out_dir=args.out_dir, out_md=args.out_md, out_csv=args.out_csv, out_frames=args.out_frames))


def cmd_report_figures(args) -> None:
    """The report's pictures: strips, per-frame plots, the side-by-side viewer and the captioned page."""
    from ..report.table import figure_spec, self_contained, write_figures

    images = write_figures(figure_spec(args.spec), args.figures, args.viewer, args.gallery)
    if args.viewer_page:
        self_contained(Path(args.viewer) / "index.html", args.viewer_page)
    if args.gallery_page:
        self_contained(args.gallery, args.gallery_page)
    log.info("report pictures: %d images, gallery %s", len(images), args.gallery)


def cmd_check_config(args) -> None:
    """Read config files as the workflow does and check them with their inputs; print what they resolve to."""
    from . import config as tconfig
    from . import configfile

    root = Path(__file__).resolve().parents[3]
    user = configfile.user_config(args.configfile)
    merged = tconfig.with_defaults(configfile.load_file(root / "config" / "config.yaml"), user)
    _, datasets = tconfig.load(merged, root / "workflow" / "schemas" / "config.schema.yaml", check_files=not args.no_files)
    for name, d in datasets.items():
        print(f"dataset {name}: {d.kind}, {len(d.frames)} frames ({d.frames[0]} .. {d.frames[-1]}), reference {d.reference}, "
              f"targets {', '.join(d.targets)}")
        for warning in d.warnings:
            print(f"warning: {warning}")


def cmd_export(args) -> None:
    from ..export.animation import export_animation
    from ..settings import ExportSettings, for_stage

    export_animation(args.rest, args.frames, args.out_dir,
                     settings=for_stage("export", {f.name: getattr(args, f.name) for f in dataclasses.fields(ExportSettings)}))


def cmd_run(args) -> None:
    from .run import run

    result = run(args.scans, args.target, args.out, cores=args.cores, animation=args.animation, cameras=args.cameras,
                 name=args.name, config=args.config, template=args.template, target_transform=args.target_transform,
                 landmarks=args.landmarks, unit=args.unit, up_axis=args.up_axis)
    for line in result.lines():
        print(line)


def _fields(specs: list[list[str]], option: str, names: str, counts: tuple[int, ...]) -> list[list[str]]:
    """The values of every ``option`` given (a list of values each), checked to be ``counts`` long."""
    for spec in specs:
        if len(spec) not in counts:
            raise ValueError(f"{option} {' '.join(spec)}: expected {names}")
    return specs


def cmd_render(args) -> None:
    from ..report.render import Row, render_strip

    rows = [Row(*s) for s in _fields(args.row, "--row", "LABEL KIND PATTERN [TRUTH]", (3, 4))]
    res = render_strip(rows, args.frames, args.out, elev=args.elev, azim=args.azim, up_axis=args.up_axis,
                       error_max=args.error_max, title=args.title)
    log.info("wrote %s (%d rows x %d frames)%s", args.out, len(rows), len(args.frames), f"; errors {res['errors']}" if res["errors"] else "")


def cmd_plots(args) -> None:
    from ..io.meshio import read_mesh
    from ..report.plots import write_plots

    caps = write_plots(args.metrics, args.out_dir, len(read_mesh(args.template).V) if args.template else None)
    log.info("wrote %s into %s", ", ".join(caps), args.out_dir)


def cmd_viewer(args) -> None:
    from ..export.viewer import Model, write_viewer

    models = [Model(*s) for s in _fields(args.model, "--model", "NAME GLB [CAPTION]", (2, 3))]
    page = write_viewer(models, args.out_dir, fps=args.fps, title=args.title, three_dir=args.three_dir)
    log.info("wrote %s (%d models)", page, len(models))


def cmd_gallery(args) -> None:
    from ..report.gallery import write_gallery

    page = write_gallery(args.out, args.images, [tuple(x) for x in args.link], title=args.title)
    log.info("wrote %s (%d images, %d links)", page, len(args.images), len(args.link))


def _set_threads(n: int) -> None:
    """Threads of the compiled kernels; a command that never loads numba (e.g. ``retarget``) does not import it."""
    from .._util._threads import request

    request(n)


# --- parser ---------------------------------------------------------------------------


def _opt(*flags: str, **kw) -> tuple:
    """One ``add_argument`` call of the table: its flags and keywords."""
    return flags, kw


def _one_of(*options: tuple) -> tuple:
    """A required choice between ``options`` (a mutually exclusive group)."""
    return (), {"one_of": options}


def _settings_options(cls) -> list[tuple]:
    """An option per field of the settings class ``cls``: ``--fps`` for ``fps``, default, allowed values and help from the field."""
    from ..settings import default_of

    options = []
    for f in dataclasses.fields(cls):
        schema, default = f.metadata["schema"], default_of(f)
        kind = schema["type"] if isinstance(schema["type"], str) else schema["type"][0]
        shown = " ".join(map(str, default)) if isinstance(default, list) else default
        text = f.metadata["description"] + ("" if default is None else f" (default: {shown})")
        kw = {"default": default, "help": text.replace("%", "%%")}
        if kind == "array":
            kw["nargs"] = "+"
        else:
            kw["type"] = {"number": float, "integer": int, "string": str}[kind]
        if "enum" in schema:
            kw["choices"] = schema["enum"]
        options.append(_opt("--" + f.name.replace("_", "-"), **kw))
    return options


MIRROR_HELP = ("the target is mirrored: use it mirrored across its x = 0 plane (faces reversed), as the workflow does "
               "for a target_transform with a negative determinant")

MANY = {"nargs": "+", "action": "extend"}
MIRROR = _opt("--mirror", action="store_true", help=MIRROR_HELP)
#: a batch job's outputs: one file per frame, the frames' names and the per-frame metrics CSV
BATCH = (_opt("--out", **MANY, required=True), _opt("--frames", **MANY), _opt("--metrics"))


class Command(NamedTuple):
    """A subcommand: the function it runs, its one-line help and its options (:func:`_opt`, :func:`_one_of`)."""

    func: Callable
    help: str
    options: tuple = ()
    #: a workflow stage: takes --params (its settings) and --threads
    stage: bool = True
    description: str | None = None


def _commands() -> dict[str, Command]:
    """Every subcommand of ``transplant``, in the order ``--help`` lists them.

    One table, one entry per command (its function, help line and options):
    it is long because there are many commands, not because it does much;
    :func:`build_parser` turns it into the parser.
    """
    from ..settings import ExportSettings

    return {
        "demo-data": Command(cmd_demo_data, "generate the synthetic demo data with ground truth", (_opt("--out", required=True),)),
        "capture": Command(cmd_capture, "bring a capture's frames into the pipeline's frame (depth images fused; crop, unit, up axis)", (
            _one_of(_opt("--scans", **MANY, help="scan files, one per frame"),
                    _opt("--depth-images", help="depth images' path pattern with {camera} and {frame}")),
            _opt("--cameras", help="the depth capture's cameras JSON (with --depth-images)"),
            *BATCH,
        )),
        "hrbf": Command(cmd_hrbf, "fit the HRBF signed distance to scans (or to a mesh)", (
            _one_of(_opt("--scans", **MANY), _opt("--mesh")), MIRROR, *BATCH,
        )),
        "template": Command(cmd_template, "reconstruct (or validate) the template mesh", (
            _opt("--scan", required=True),
            _opt("--given"),
            _opt("--normals-k", type=int, help="neighbours for the normals of a scan without them (default: hrbf.normals_k's)"),
            _opt("--out", required=True),
        )),
        "track": Command(cmd_track, "track the template through frames (paper Sec. 2)", (
            _opt("--template", required=True),
            _opt("--hrbf", **MANY, required=True),
            _opt("--init", help="the tracked previous frame (default: the template)"),
            _opt("--before", help="the frame tracked before --init: the first frame is then predicted from the two"),
            _opt("--resume", help="the tracking state (JSON, --state of the job before) of the frames up to --init: the run continues from it"),
            _opt("--state", help="write the tracking state after the last frame here (JSON), for the next job to --resume"),
            *BATCH,
        )),
        "register": Command(cmd_register, "register the reference frame onto the target (paper Sec. 3)", (
            _opt("--source", required=True), _opt("--target", required=True), _opt("--target-hrbf", required=True), MIRROR,
            _opt("--out", required=True), _opt("--metrics"),
            _opt("--frame", help="write the registration's frame (its source -> target pre-alignment, JSON) here, for retarget --frame"),
        )),
        "retarget": Command(cmd_retarget, "deformation transfer onto the registered reference (paper Sec. 4.1)", (
            _opt("--reference", required=True),
            _opt("--registered", required=True),
            _opt("--frame", help="the registration's frame JSON (register --frame): its source -> target pre-alignment places the animation "
                 "in the target's frame (default: a similarity fitted to the registered mesh)"),
            _opt("--input", **MANY, required=True),
            *BATCH,
        )),
        "bind": Command(cmd_bind, "bind the target mesh to the registered reference (paper Sec. 4.2)", (
            _opt("--registered", required=True), _opt("--target", required=True), MIRROR, _opt("--out", required=True),
        )),
        "transfer-setup": Command(cmd_transfer_setup, "precompute the transfer's system for a target and its binding, once for every "
                                  "transplant job (paper Sec. 4.2)", (
            _opt("--target", required=True), MIRROR, _opt("--binding", required=True),
            _opt("--out", required=True, help="the set-up file (.npz) to write"),
        )),
        "transplant": Command(cmd_transplant, "transfer retargeted frames onto the target mesh (paper Sec. 4.2)", (
            _opt("--target", required=True),
            _opt("--mirror", action="store_true", help=MIRROR_HELP + "; the transplanted frames are mirrored back"),
            _opt("--binding", required=True),
            _opt("--setup", help="the target's set-up file from transfer-setup (default: computed by this job)"),
            _opt("--registered", required=True),
            _opt("--input", **MANY, required=True),
            *BATCH,
        )),
        "evaluate": Command(cmd_evaluate, "accuracy of a run against ground truth (demo data)", (
            _opt("--results", default=".", help="results/{dataset} (where files not given below are looked for)"),
            _opt("--track-files", **MANY, help="tracked frames, one per --frames entry"),
            _opt("--transplant-files", **MANY, help="transplanted frames, one per --frames entry"),
            _opt("--registered", help="the registered reference mesh"),
            _opt("--truth", required=True, help="the demo data directory"),
            _opt("--target-truth", help="the target's ground truth directory (target.ply, target_truth/, correspondence.ply; default: --truth)"),
            _opt("--frames", **MANY, required=True),
            _opt("--reference", required=True),
            _opt("--out-csv", required=True),
            _opt("--out-json", required=True),
        )),
        "report-figures": Command(cmd_report_figures, "the report's strips, plots, viewer page and captioned picture page", (
            _opt("--spec", required=True, help="JSON: dataset, frames (shown), scans/source ({frame: file}), source_label, "
                 "template, metrics (dir), source_glb, fps, up_axis, targets ({name: {frames, truth, metrics, glb}})"),
            _opt("--figures", required=True, help="directory of the strips and plots"),
            _opt("--viewer", required=True, help="directory of the viewer page"),
            _opt("--gallery", required=True, help="the captioned picture page (HTML)"),
            _opt("--viewer-page", help="also write the viewer as one self-contained HTML file (for Snakemake's report)"),
            _opt("--gallery-page", help="also write the picture page as one self-contained HTML file"),
        )),
        "report": Command(cmd_report, "write Table 1 from benchmarks and metrics", (
            _opt("--accuracy", help="accuracy summary JSON to append (demo data; single target)"),
            _opt("--dataset", required=True),
            _opt("--columns", help="one Table 1 column per target, as JSON {target: {mesh, benchmarks: [TSV...], metrics: [CSV...], "
                 "accuracy: JSON}}: that target's files; --benchmarks and --metrics then give the reconstruction's, shared by every column"),
            _opt("--kind", default="scans", choices=["scans", "animation", "demo"]),
            _opt("--target", help="the target mesh (single target, without --columns)"),
            _opt("--source-mesh"),
            _opt("--results"),
            _opt("--benchmarks", **MANY, help="benchmark TSVs (default: every one below benchmarks/{dataset})"),
            _opt("--metrics", **MANY, help="per-frame metrics CSVs (default: every one below results/{dataset}/metrics)"),
            _opt("--n-frames", type=int, help="number of frames (default: the tracked frames found)"),
            _opt("--warning", action="append", default=[], help="a warning to list in the report (repeatable)"),
            _opt("--out-dir", help="write table1.md, table1.csv and frame_timings.csv here (default: results/{dataset}/report)"),
            _opt("--out-md"),
            _opt("--out-csv"),
            _opt("--out-frames"),
        )),
        "check-config": Command(cmd_check_config, "check config files as the workflow reads them (with YAML line numbers)", (
            _opt("configfile", nargs="+", help="the files given to snakemake's --configfile, in order"),
            _opt("--no-files", action="store_true", help="check the config only, not the input files it names"),
        ), stage=False),
        "run": Command(cmd_run, "the whole pipeline on SCANS and TARGET into a folder, with a progress bar", (
            _opt("scans", help="the frames: a path pattern with {frame} (e.g. 'scans/scan_{frame}.ply') or a folder of them"),
            _opt("target", help="the mesh that receives the animation (OBJ, PLY, glb/glTF, OFF, STL)"),
            _opt("-o", "--out", default="transplant-out", help="output folder (default: transplant-out)"),
            _opt("--animation", action="store_true", help="SCANS is a mesh animation (same connectivity each frame), not scans"),
            _opt("--cameras", help="SCANS is a depth capture's images ({camera} and {frame}); this is its cameras JSON"),
            _opt("--template", help="a template mesh (default: reconstructed from the first scan)"),
            _opt("--target-transform", help="YAML/JSON file of the 4x4 matrix mapping the target into the scans' frame"),
            _opt("--landmarks", help="YAML/JSON file of landmark pairs [source, target]"),
            _opt("--unit", choices=["mm", "cm", "m", "in"], help="unit of the scan files"),
            _opt("--up-axis", choices=["X", "Y", "Z", "-X", "-Y", "-Z"], help="up direction of the scan files"),
            _opt("--name", default="capture", help="dataset name: results go to DIR/results/NAME (default: capture)"),
            _opt("--config", help="YAML file of more settings, merged (track:, export:, ...; datasets.NAME adds dataset keys)"),
            _opt("--cores", type=int, default=2, help="cores (default: 2)"),
        ), stage=False, description="Run the whole pipeline on a capture (or a mesh animation) and a target: writes DIR/config.yaml, "
           "runs the workflow in DIR and prints where the exports, the report and Table 1 are."),
        "export": Command(cmd_export, "write a mesh animation as OBJ + PC2/MDD, USD and glTF", (
            _opt("--rest", required=True, help="rest mesh (the target, or the template for the source)"),
            _opt("--frames", **MANY, required=True, help="frame meshes in playing order (or --frames=FILE once a frame)"),
            _opt("--out-dir", required=True, help="directory of the exported files"),
            *_settings_options(ExportSettings),
        ), stage=False),
        "render": Command(cmd_render, "render a strip of scans and meshes at chosen frames (PNG, headless)", (
            _opt("--row", nargs="+", action="append", required=True, metavar="ARG",
                 help="LABEL KIND PATTERN [TRUTH]: KIND one of points, mesh, error; PATTERN (and TRUTH) contain {frame}"),
            _opt("--frames", nargs="+", required=True, help="frame names"),
            _opt("--out", required=True, help="output PNG"),
            _opt("--elev", type=float, default=15.0),
            _opt("--azim", type=float, default=-30.0),
            _opt("--up-axis", default="Y", choices=("Y", "Z")),
            _opt("--error-max", type=float, help="top of the heat-map scale, fraction of the diagonal"),
            _opt("--title"),
        ), stage=False),
        "plots": Command(cmd_plots, "per-frame plots from a run's metrics CSVs", (
            _opt("--metrics", required=True, help="results/{dataset}/metrics"),
            _opt("--out-dir", required=True),
            _opt("--template", help="template mesh, to show pruned correspondences as fractions of its vertices"),
        ), stage=False),
        "viewer": Command(cmd_viewer, "write an offline HTML page playing glb animations side by side", (
            _opt("--model", nargs="+", action="append", required=True, metavar="ARG", help="NAME GLB [CAPTION]"),
            _opt("--out-dir", required=True),
            _opt("--fps", type=float, default=25.0),
            _opt("--title", default="transplant: animations"),
            _opt("--three-dir", help="three.js package directory (default .tools/node_modules/three)"),
        ), stage=False),
        "gallery": Command(cmd_gallery, "write the report's picture page", (
            _opt("--out", required=True, help="output HTML"),
            _opt("--images", nargs="*", default=[], help="PNG files (captions from captions.json beside them)"),
            _opt("--link", nargs=3, action="append", default=[], metavar=("TITLE", "PAGE", "CAPTION"), help="a further page"),
            _opt("--title", default="transplant report"),
        ), stage=False),
    }


def _add(parser, flags: tuple, kw: dict) -> None:
    if "one_of" in kw:
        group = parser.add_mutually_exclusive_group(required=True)
        for f, k in kw["one_of"]:
            group.add_argument(*f, **k)
    else:
        parser.add_argument(*flags, **kw)


def build_parser() -> argparse.ArgumentParser:
    """The ``transplant`` command line: one subparser per :func:`_commands` entry."""
    ap = argparse.ArgumentParser(prog="transplant", description=__doc__.split("\n")[0])
    ap.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = ap.add_subparsers(dest="command", required=True)
    for name, c in _commands().items():
        p = sub.add_parser(name, help=c.help, description=c.description or c.help[0].upper() + c.help[1:] + ".")
        p.set_defaults(func=c.func, threads=None)
        if c.stage:
            p.add_argument("--params", default=None, help="stage settings as a JSON object")
            p.add_argument("--threads", type=int, default=None, help="threads of the compiled HRBF kernel (default: every core)")
        p.add_argument("--log", default=None, help="also write the log to this file")
        # also after the command (transplant export -v), without resetting a -v given before it
        p.add_argument("-v", "--verbose", action="store_true", default=argparse.SUPPRESS, help="debug logging")
        for flags, kw in c.options:
            _add(p, flags, kw)
    return ap


# --- running a command ------------------------------------------------------------------


def configure_logging(log_path: str | None, verbose: bool) -> None:
    """Log to stderr and, when ``log_path`` is given, to that file (replacing earlier handlers)."""
    fmt = logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s")
    handlers: list[logging.Handler] = [logging.StreamHandler(sys.stderr)]
    if log_path:
        Path(log_path).parent.mkdir(parents=True, exist_ok=True)
        if os.path.islink(log_path):  # a link planted where the log goes is replaced, not written through
            os.unlink(log_path)
        handlers.append(logging.FileHandler(log_path, mode="w"))
    for h in list(log.handlers):
        log.removeHandler(h)
        h.close()
    for h in handlers:
        h.setFormatter(fmt)
        log.addHandler(h)
    log.setLevel(logging.DEBUG if verbose else logging.INFO)


def call(name: str, func: Callable[[argparse.Namespace], None], args: argparse.Namespace) -> int:
    """Call ``func(args)`` and map its errors to exit codes.

    2: a ``ValueError`` (bad input); 3: a ``RuntimeError`` (the computation
    failed); 4: an ``OSError`` (an input could not be read or an output not
    written: disk full, permissions), printed as one line that names the
    file and the fix.
    """
    from ..io.meshio import OutputError, output_error

    t = time.perf_counter()
    try:
        func(args)
    except ValueError as exc:
        log.error("transplant %s: error: %s", name, exc)
        return 2
    except RuntimeError as exc:
        log.error("transplant %s: failed: %s", name, exc)
        return 3
    except OutputError as exc:
        log.error("transplant %s: %s", name, exc.strerror)
        return 4
    except OSError as exc:
        if exc.errno in (errno.ENOSPC, getattr(errno, "EDQUOT", errno.ENOSPC)):
            log.error("transplant %s: %s", name, output_error(exc.filename or "an output", exc).strerror)
        else:
            log.error("transplant %s: %s: %s; check that it exists and is readable (or writable), then rerun",
                      name, exc.filename or "a file", exc.strerror or exc)
        return 4
    log.info("%s done in %.2f s", name, time.perf_counter() - t)
    return 0


def main(argv: list[str] | None = None) -> int:
    """``transplant <command> ...``: parse ``argv`` (default ``sys.argv[1:]``), log, run the command.

    Returns
    -------
    int
        0 on success, 2 on bad input (``ValueError``), 3 on a failed
        computation (``RuntimeError``), 4 on a file that cannot be read or
        written (``OSError``).
    """
    args = build_parser().parse_args(sys.argv[1:] if argv is None else list(argv))
    configure_logging(args.log, args.verbose)

    def command(a) -> None:
        if a.threads is not None:
            _set_threads(a.threads)
        a.func(a)

    return call(args.command, command, args)


if __name__ == "__main__":
    sys.exit(main())
