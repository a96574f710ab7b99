"""Workflow configuration: validation against the JSON schema, defaults,
dataset resolution (frame discovery, reference frame, chunking).

The workflow (``workflow/rules/common.smk``) calls :func:`load` once at parse
time; the same functions are unit-tested without Snakemake.
"""

from __future__ import annotations

import copy
import glob
import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from ..io.inputs import check_folder, inspect_mesh, inspect_points  # noqa: F401 - part of this module's interface
from ..io.meshio import natural_key
from .._util.messages import MAX_SHOWN, allowed, short  # noqa: F401 - part of this module's interface

#: Longest chain of dependent jobs the workflow creates (Snakemake's DAG
#: traversal recurses per job and fails on chains of ~500).
MAX_CHAIN = 200


#: Most problems listed in a validation message.
MAX_PROBLEMS = 20


def _path(err) -> str:
    return short(".".join(str(p) for p in err.absolute_path) or "<top level>").strip("'\"")


def _describe(err) -> str:
    where = _path(err)
    if err.validator == "additionalProperties":
        allowed_keys = sorted(err.schema.get("properties", {}))
        extra = sorted(set(err.instance) - set(allowed_keys)) if isinstance(err.instance, dict) else []
        keys = ", ".join(short(k) for k in extra[:10]) + (f" and {len(extra) - 10} more" if len(extra) > 10 else "")
        return f"unknown config key {keys} in {where}; allowed keys there: {', '.join(allowed_keys)}"
    if err.validator == "pattern" and "frame" in str(err.schema.get("pattern", "")):
        return f"config key {where} = {short(err.instance)} has no {{frame}} placeholder; write e.g. 'scans/{{frame}}.ply'"
    if err.validator == "required":
        return f"config {where}: {short(err.message)}"
    hint = ""
    if isinstance(err.instance, str) and re.fullmatch(r"[-+]?0[0-9]+", err.instance):
        hint = " (a number with a leading zero is read as text, as frame names are: write it without the zero)"
    if err.validator in ("anyOf", "oneOf", "type", "minimum", "maximum", "exclusiveMinimum", "exclusiveMaximum", "enum", "const"):
        # the key's own sub-schema: every alternative, not one branch's complaint
        return f"config key {where} has bad value {short(err.instance)}{hint}; allowed: {allowed(err.schema)}"
    return f"config key {where} has bad value {short(err.instance)}{hint}: {short(err.message)}"


def load_schema(path: str | os.PathLike) -> dict:
    with open(path) as fh:
        return yaml.load(fh, Loader=getattr(yaml, "CSafeLoader", yaml.SafeLoader))


def check(config: dict, schema: dict) -> None:
    """Raise ``ValueError`` listing every place where ``config`` does not fit ``schema``.

    Snakemake's ``validate`` stops at the first problem and reports
    jsonschema's own message; this lists them all (up to
    :data:`MAX_PROBLEMS`), each naming the key path (e.g.
    ``datasets.face.reference_frame``), the bad value and the allowed values
    or the fix.
    """
    import jsonschema

    validator = jsonschema.Draft202012Validator(schema)
    errors = sorted(validator.iter_errors(config), key=lambda e: list(map(str, e.absolute_path)))
    if errors:
        lines = [_describe(e) for e in errors[:MAX_PROBLEMS]]
        if len(errors) > MAX_PROBLEMS:
            lines.append(f"... and {len(errors) - MAX_PROBLEMS} more problems")
        raise ValueError("invalid configuration:\n  " + "\n  ".join(lines))


def validate(config: dict, schema_path: str | os.PathLike) -> dict:
    """Validate ``config`` against the schema file ``schema_path`` and return a copy with defaults filled.

    The problems are listed by :func:`check`; the defaults are filled by
    Snakemake's ``snakemake.utils.validate(..., set_default=True)`` (every
    key the schema gives a default, at every level); then the datasets'
    rules the schema cannot express are checked (one source of frames, the
    target keys, names, transforms).

    Raises
    ------
    ValueError
        Listing every problem, each naming the key path, the bad value and
        the fix.
    """
    from snakemake.utils import validate as fill_defaults

    cfg = copy.deepcopy(dict(config or {}))
    check(cfg, load_schema(schema_path))
    fill_defaults(cfg, str(schema_path), set_default=True)
    for name, ds in cfg["datasets"].items():
        sources = [k for k in ("scans", "animation", "depth", "demo") if k in ds]
        if len(sources) != 1:
            raise ValueError(
                f"dataset {name!r} must give exactly one of 'scans', 'animation', 'depth' or 'demo' (it gives "
                f"{', '.join(sources) or 'none'}); e.g. scans: 'path/to/scan_{{frame}}.ply'"
            )
        if "targets" in ds and ("target" in ds or "target_transform" in ds):
            raise ValueError(
                f"dataset {name!r} gives both 'targets:' and 'target:'/'target_transform:'; move the single target "
                "into the 'targets:' map (name: {mesh: ..., target_transform: ...})"
            )
        if "demo" in ds and "targets" in ds:
            raise ValueError(
                f"dataset {name!r}: a demo dataset generates its targets; remove 'targets:' and list extra generated "
                "targets under demo.extra_targets (name: vertex factor)"
            )
        if "demo" not in ds and "target" not in ds and "targets" not in ds:
            raise ValueError(f"dataset {name!r} has no 'target:' or 'targets:'; give the mesh that receives the animation")
        _check_capture_keys(name, ds)
        if "animation" in ds and "template" in ds:
            raise ValueError(f"dataset {name!r}: 'template' is only used with 'scans' (an animation is its own template); remove it")
        check_dataset_name(name)
        if ds.get("target_transform") is not None:
            check_transform(ds["target_transform"], f"datasets.{name}.target_transform")
        for tname, tgt in (ds.get("targets") or {}).items():
            check_target_name(tname, f"datasets.{name}.targets")
            if tgt.get("target_transform") is not None:
                check_transform(tgt["target_transform"], f"datasets.{name}.targets.{tname}.target_transform")
        for tname in ((ds.get("demo") or {}).get("extra_targets") or {}):
            check_target_name(tname, f"datasets.{name}.demo.extra_targets")
            if tname == "target":
                raise ValueError(
                    f"datasets.{name}.demo.extra_targets: 'target' is the demo's first target (demo.target_factor); "
                    "give the extra target another name"
                )
    return cfg


#: Directory names a dataset's results folder already uses: no target may take them.
RESERVED_TARGET_NAMES = frozenset(
    {"data", "hrbf", "track", "metrics", "report", "export", "source", "template.ply", "register", "retarget", "bind", "transplant"}
)


def check_target_name(name: str, key: str = "targets") -> None:
    """Raise ``ValueError`` unless ``name`` can name a target.

    A target's results go to ``results/{dataset}/{name}/``: the name must be
    a safe directory name (:func:`check_dataset_name`'s rule) and none of
    :data:`RESERVED_TARGET_NAMES`, the folders the dataset's shared results
    use (``export/source/`` holds the source's export).
    """
    try:
        check_dataset_name(name)
    except ValueError:
        raise ValueError(
            f"{key}: target name {short(name)} is not a safe directory name: use letters, digits, '_', '-' and '.', "
            "not starting with '.', at most 100 characters (e.g. 'horse_dense')"
        ) from None
    if name in RESERVED_TARGET_NAMES:
        raise ValueError(
            f"{key}: target name {short(name)} is taken by the dataset's own results folders "
            f"({', '.join(sorted(RESERVED_TARGET_NAMES))}); rename the target (e.g. '{name}_target')"
        )


def check_dataset_name(name: str) -> None:
    """Raise ``ValueError`` unless ``name`` is a safe path component.

    A dataset's results go to ``results/{name}/``: the name must be one
    directory name (letters, digits, ``_``, ``-``, ``.``), not start with a
    dot (``.``, ``..`` and hidden directories) and not be longer than 100
    characters.
    """
    if not re.fullmatch(r"[A-Za-z0-9_-][A-Za-z0-9_.-]{0,99}", str(name)):
        raise ValueError(
            f"dataset name {short(name)} is not a safe directory name: use letters, digits, '_', '-' and '.', "
            "not starting with '.', at most 100 characters (e.g. 'face_2024')"
        )


#: Largest relative difference between the scales of a ``target_transform``'s
#: axes that still counts as a uniform scale (rotations typed with 4 digits pass).
SCALE_TOLERANCE = 1e-3


def check_transform(T, key: str = "target_transform"):
    """``T`` as a (4, 4) float array after checking it is a similarity: rotation, uniform scale, translation.

    A reflection (a negative determinant: a mirrored target) is allowed;
    :func:`split_mirror` separates it.

    Raises
    ------
    ValueError
        Naming ``key`` when ``T`` is not 4x4, holds a non-finite entry, has a
        last row other than ``0 0 0 1``, a singular linear part, or scales
        its axes differently (more than :data:`SCALE_TOLERANCE` apart).
    """
    import numpy as np

    try:
        A = np.asarray(T, dtype=np.float64)
    except (TypeError, ValueError):
        A = np.empty(0)
    bad = f"config key {key} is not an invertible affine 4x4 matrix"
    if A.shape != (4, 4):
        raise ValueError(f"{bad}: got {short(T)}; give 4 rows of 4 numbers")
    if not np.isfinite(A).all():
        raise ValueError(f"{bad}: it has a non-finite entry (NaN or inf) in {A.tolist()}; give finite numbers")
    if not np.allclose(A[3], [0, 0, 0, 1]):
        raise ValueError(f"{bad}: its last row is {A[3].tolist()}; it must be [0, 0, 0, 1]")
    L = A[:3, :3]
    scale = max(np.abs(L).max(), 1e-300)
    if abs(np.linalg.det(L / scale)) < 1e-9:
        raise ValueError(
            f"{bad}: its 3x3 linear part {L.tolist()} is singular (determinant {np.linalg.det(L):.3g}); "
            "give a rigid or similarity transform"
        )
    sv = np.linalg.svd(L, compute_uv=False)
    if sv[0] > sv[-1] * (1 + SCALE_TOLERANCE):
        raise ValueError(
            f"config key {key} scales the target's axes differently (by {', '.join(f'{x:.4g}' for x in sv)} along its "
            "principal axes); it must be a similarity (rotation, one uniform scale, translation, optionally a mirror): "
            "stretch the target mesh itself (e.g. trimesh apply_transform) and give the similarity here"
        )
    return A


def split_mirror(T) -> tuple:
    """``(T', mirrored)``: a checked ``target_transform`` as ``T' @ M``, ``M`` the mirror ``x -> -x``, when it reflects.

    A mirrored target (``det < 0``) is handled by mirroring the target mesh
    across its own ``x = 0`` plane (its faces reversed, so its normals still
    point outwards) and registering it with ``T' = T @ M``, a proper
    similarity; the transplanted frames are mirrored back. A transform that
    does not reflect gives ``(T, False)``.

    Examples
    --------
    >>> T, m = split_mirror([[-2, 0, 0, 1], [0, 2, 0, 0], [0, 0, 2, 0], [0, 0, 0, 1]])
    >>> T.tolist()[0], m
    ([2.0, 0.0, 0.0, 1.0], True)
    """
    import numpy as np

    A = check_transform(T)
    if np.linalg.det(A[:3, :3]) > 0:
        return A, False
    return A @ np.diag([-1.0, 1.0, 1.0, 1.0]), True


#: Longest frame name in UTF-8 bytes: a chunk folder is named ``{first}-{last}``
#: and a frame's file ``{frame}.npz``, which keeps both far below the 255 bytes
#: a file name may have.
MAX_FRAME_BYTES = 100

#: Characters no frame name may hold: path separators, the wildcard braces
#: of Snakemake's patterns, glob and shell metacharacters, quotes and controls.
_FRAME_FORBIDDEN = re.compile(r"[/\\{}*?\[\]<>|:\"'`$\x00-\x1f\x7f]")


def check_frame_name(frame: str, pattern: str = "{frame}") -> None:
    """Raise ``ValueError`` unless ``frame`` (the ``{frame}`` part of a file name) can name a frame.

    A frame names files and, with the frames around it, a chunk folder
    (``results/{dataset}/{stage}/{first}-{last}/``), and it is passed to
    the jobs on their command line. So it must not be ``.`` or ``..`` or
    start with ``.`` (a frame ``..`` would make a chunk folder the target's
    own results folder), must not start with ``-`` (read as an option), must
    hold none of ``/ \\ { } * ? [ ] < > | : " ' ` $`` or control characters,
    and must be at most :data:`MAX_FRAME_BYTES` bytes long.

    Examples
    --------
    >>> check_frame_name("0042")
    >>> check_frame_name("..", "f_{frame}.ply")
    Traceback (most recent call last):
    ...
    ValueError: file 'f_...ply' (pattern 'f_{frame}.ply') has the frame name '..', which cannot name a frame: it starts with '.'; rename the file (frame names are the part '{frame}' matches: letters, digits, '_', '-', '.', '+', '=', '@', ',', '~', spaces, not starting with '.' or '-', at most 100 bytes)
    """
    why = None
    if frame.startswith((".", "-")):
        why = f"it starts with {frame[0]!r}"
    elif _FRAME_FORBIDDEN.search(frame):
        why = f"it holds {_FRAME_FORBIDDEN.search(frame).group()!r}"
    elif len(frame.encode("utf-8", "surrogateescape")) > MAX_FRAME_BYTES:
        why = f"it is {len(frame.encode('utf-8', 'surrogateescape'))} bytes long, more than {MAX_FRAME_BYTES}"
    elif frame != frame.strip():
        why = "it starts or ends with a space"
    if why:
        raise ValueError(
            f"file {short(pattern.replace('{frame}', frame), 400)} (pattern {short(pattern, 400)}) has the frame name {short(frame)}, "
            f"which cannot name a frame: {why}; rename the file (frame names are the part '{{frame}}' matches: letters, "
            f"digits, '_', '-', '.', '+', '=', '@', ',', '~', spaces, not starting with '.' or '-', at most {MAX_FRAME_BYTES} bytes)"
        )


def discover_frames(pattern: str) -> list[str]:
    """Frame names matched by a ``{frame}`` path pattern, in natural order.

    Parameters
    ----------
    pattern : str
        e.g. ``"scans/frame_{frame}.ply"``. Relative to the working directory.

    Raises
    ------
    ValueError
        When nothing matches (naming the pattern and the directory searched,
        or that directory when it cannot be read), when a frame name breaks
        :func:`check_frame_name`'s rule, or when numbered frames come with
        files whose frame part is not a number (a stray ``001_backup.ply``
        beside ``001.ply``).

    Examples
    --------
    >>> import tempfile, pathlib
    >>> d = pathlib.Path(tempfile.mkdtemp())
    >>> for f in ("s10.ply", "s2.ply", "s1.ply"): _ = (d / f).write_text("x")
    >>> discover_frames(str(d / "s{frame}.ply"))
    ['1', '2', '10']
    """
    if pattern.count("{frame}") != 1:
        raise ValueError(f"pattern {pattern!r} must contain '{{frame}}' exactly once")
    head, tail = pattern.split("{frame}")
    regex = re.compile(re.escape(head) + r"(?P<frame>[^/]+?)" + re.escape(tail) + r"$")
    frames = []
    for path in glob.glob(glob.escape(head) + "*" + glob.escape(tail)):
        m = regex.match(path)
        if m:
            frames.append(m.group("frame"))
    if not frames:
        # the folder the frame part's files are in: 'scans/' of 'scans/{frame}.ply' and of 'scans/f_{frame}.ply'
        where = Path(os.path.dirname(head) or ".")
        check_folder(where, "scans")
        raise ValueError(
            f"pattern {pattern!r} matched no files (searched {where.resolve()}); check the path, "
            "which is relative to the directory snakemake runs in"
        )
    frames = sorted(frames, key=natural_key)
    for frame in frames:
        check_frame_name(frame, pattern)
    numeric = [f for f in frames if f.isdigit()]
    stray = [f for f in frames if not f.isdigit()]
    if numeric and stray:
        files = ", ".join(repr(pattern.replace("{frame}", f)) for f in stray[:5])
        raise ValueError(
            f"pattern {pattern!r} matches numbered frames ({numeric[0]!r} .. {numeric[-1]!r}) and also "
            f"{len(stray)} file(s) whose frame part is not a number: {files}; they would be tracked as frames "
            "between the numbered ones. Move them out of the folder or make the pattern match only the frames"
        )
    return frames


def frame_gaps(frames: list[str]) -> list[str]:
    """Warnings for missing numbers in numbered frames (``1, 2, 4`` misses ``3``).

    Examples
    --------
    >>> frame_gaps(["001", "002", "005"])
    ['frame numbering has a gap: 3-4 missing between 002 and 005 (the tracker goes from 002 straight to 005)']
    >>> frame_gaps(["a", "b"])
    []
    """
    if not frames or not all(f.isdigit() for f in frames):
        return []
    out = []
    for a, b in zip(frames, frames[1:]):
        if int(b) - int(a) > 1:
            missing = f"{int(a) + 1}" if int(b) - int(a) == 2 else f"{int(a) + 1}-{int(b) - 1}"
            out.append(f"frame numbering has a gap: {missing} missing between {a} and {b} (the tracker goes from {a} straight to {b})")
    return out


def chunks(frames: list[str], per_job: int, *, chained: bool = False) -> list[list[str]]:
    """Split frames into consecutive jobs of ``per_job`` frames.

    With ``chained=True`` (each job depends on the previous one), the job size
    grows so that at most :data:`MAX_CHAIN` jobs are chained.
    """
    size = max(1, int(per_job))
    if chained:
        size = max(size, math.ceil(len(frames) / MAX_CHAIN))
    return [frames[i : i + size] for i in range(0, len(frames), size)]


#: Least frames a job of each per-frame stage gets with ``frames_per_job: auto``:
#: enough that the job's start-up (interpreter, imports, set-up) stays small
#: against its computing. A retargeted frame costs about as much as reading
#: and writing it (one solve with a factorisation made once per job) and does
#: not depend on the other frames of its job, so retargeting takes a thousand
#: frames a job: a long animation of a few thousand vertices is retargeted
#: faster by one job than by several that each pay the start-up.
MIN_FRAMES_PER_JOB = {"hrbf": 10, "track": 10, "retarget": 1000, "transplant": 20}

#: Jobs per stage that ``frames_per_job: auto`` aims at by default (the
#: config key ``parallel_jobs``: a laptop's or workstation's cores; a
#: cluster's nodes). It does not depend on ``--cores``, so that a rerun with
#: other cores finds every chunk it computed before.
AUTO_JOBS = 4

#: Stages whose jobs run one after the other (each resumes from the previous
#: one's state; ``rules/common.smk`` chains the chunks of exactly these): more
#: jobs would not run at once, so ``parallel_jobs`` does not split them further
#: than :data:`AUTO_JOBS`.
CHAINED_STAGES = ("track",)


def frames_per_job(setting, n_frames: int, stage: str, jobs: int = AUTO_JOBS) -> int:
    """Frames per job of ``stage`` for a ``frames_per_job`` setting.

    Parameters
    ----------
    setting : int or 'auto'
        A number is used as it is. ``'auto'`` splits the frames into about
        ``jobs`` jobs (:data:`AUTO_JOBS` for a chained stage), with at least
        :data:`MIN_FRAMES_PER_JOB` frames a job.
    n_frames : int
    stage : str
        A key of :data:`MIN_FRAMES_PER_JOB`.
    jobs : int
        The jobs that run at once where the workflow runs (config key
        ``parallel_jobs``).

    Examples
    --------
    >>> frames_per_job("auto", 40, "transplant"), frames_per_job("auto", 1000, "transplant"), frames_per_job(7, 1000, "hrbf")
    (20, 250, 7)
    >>> frames_per_job("auto", 10000, "transplant", jobs=100), frames_per_job("auto", 10000, "retarget", jobs=100)
    (100, 1000)
    >>> frames_per_job("auto", 2000, "track", jobs=100)  # a chain: as with the default
    500
    """
    if setting != "auto":
        return max(1, int(setting))
    if stage in CHAINED_STAGES:
        jobs = AUTO_JOBS
    return max(MIN_FRAMES_PER_JOB[stage], math.ceil(n_frames / max(1, int(jobs))))


def demo_frame_names(n_frames: int) -> list[str]:
    """Frame names written by the demo generator (``000``, ``001``, ...)."""
    width = max(3, len(str(n_frames - 1)))
    return [f"{i:0{width}d}" for i in range(n_frames)]


@dataclass
class Target:
    """One target of a dataset: the mesh that receives the animation."""

    name: str
    mesh: str
    transform: list | None = None
    #: config key of the mesh, for error messages (``target`` or ``targets.{name}.mesh``)
    key: str = "target"
    #: the demo's ground truth of this target (``target.ply``, ``target_truth/``, ``correspondence.ply``)
    truth_dir: str | None = None
    #: vertex count, from the file header; filled by :func:`check_inputs`
    vertices: int | None = None
    #: landmark pairs [source, target] of the registration (vertex indices or points), or None
    landmarks: list | None = None


@dataclass
class Dataset:
    """A resolved dataset: where its inputs are and which frames it has."""

    name: str
    kind: str  # {'scans', 'animation', 'demo'}
    frames: list[str]
    pattern: str  # per-frame input pattern with {frame}
    targets: dict  # name -> Target, in config order
    template: str | None
    reference: str
    demo: dict | None = None
    demo_dir: str | None = None
    extra: dict = field(default_factory=dict)
    #: points per frame (scans) or vertices (animation), from the file headers; filled by :func:`check_inputs`
    sizes: dict = field(default_factory=dict)
    #: problems that do not stop the run (frame-numbering gaps, ...), shown in the log and the report
    warnings: list = field(default_factory=list)
    #: the given ``crop``, ``unit`` and ``up_axis`` (:data:`CONVERT_KEYS`) that are not null
    capture: dict = field(default_factory=dict)
    #: a depth capture: ``images`` (pattern with ``{camera}`` and ``{frame}``), ``cameras`` (the JSON file) and
    #: ``names`` (the cameras' names; None for the demo's, written by its job); None for scan files
    depth: dict | None = None

    def input(self, frame: str) -> str:
        """The input file of ``frame`` (of a depth capture: the first camera's image)."""
        return self.pattern.replace("{frame}", frame)

    def inputs(self, frame: str) -> list[str]:
        """Every input file of ``frame``: one scan or mesh, or a depth capture's image of each camera."""
        if self.depth is None or self.depth["names"] is None:
            return [self.input(frame)]
        return [self.depth["images"].replace("{frame}", frame).replace("{camera}", c) for c in self.depth["names"]]

    @property
    def converted(self) -> bool:
        """Whether the scans pass the workflow's ``capture`` stage (depth images fused, ``crop``/``unit``/``up_axis`` applied)."""
        return self.depth is not None or bool(self.capture)

    @property
    def first_target(self) -> Target:
        return next(iter(self.targets.values()))

    @property
    def target(self) -> str:
        """The first target's mesh (the only one of a single-target dataset)."""
        return self.first_target.mesh

    @property
    def transform(self) -> list | None:
        return self.first_target.transform

    @property
    def target_vertices(self) -> int | None:
        return self.first_target.vertices


def demo_target_dir(demo_dir: str, name: str) -> str:
    """Where the demo writes target ``name``: ``data/`` for the first (``target``), ``data/targets/{name}`` for extras."""
    return demo_dir if name == "target" else f"{demo_dir}/targets/{name}"


def _targets(name: str, ds: dict, demo_dir: str | None) -> dict:
    """The targets of one validated dataset entry, in config order."""
    if "demo" in ds:
        names = ["target", *((ds["demo"].get("extra_targets") or {}))]
        return {
            t: Target(t, f"{demo_target_dir(demo_dir, t)}/target.ply", ds.get("target_transform"), f"datasets.{name}.demo",
                      demo_target_dir(demo_dir, t), landmarks=ds.get("landmarks"))
            for t in names
        }
    if "targets" in ds:
        return {
            t: Target(t, spec["mesh"], spec.get("target_transform"), f"datasets.{name}.targets.{t}.mesh",
                      landmarks=spec.get("landmarks"))
            for t, spec in ds["targets"].items()
        }
    stem = Path(ds["target"]).stem
    check_target_name(stem, f"datasets.{name}.target (a single target is named after its file)")
    return {stem: Target(stem, ds["target"], ds.get("target_transform"), "target", landmarks=ds.get("landmarks"))}


def resolve_dataset(name: str, ds: dict, results: str = "results") -> Dataset:
    """Turn one validated dataset entry into a :class:`Dataset`.

    Raises
    ------
    ValueError
        No frames, missing target/template file, or a reference frame that is
        not among the frames.
    """
    depth = None
    if "demo" in ds:
        demo_dir = f"{results}/{name}/data"
        frames = in_range = demo_frame_names(int(ds["demo"]["n_frames"]))
        kind, pattern, template = "demo", f"{demo_dir}/scans/{{frame}}.ply", None
        if ds["demo"].get("capture") == "depth":  # the demo job writes depth images (transplant.demo.scanner.write_depth_capture)
            depth = {"images": f"{demo_dir}/depth/{{camera}}/{{frame}}.png", "cameras": f"{demo_dir}/depth/cameras.json", "names": None}
    else:
        demo_dir = None
        key = next(k for k in ("scans", "animation", "depth") if k in ds)
        kind = "animation" if key == "animation" else "scans"
        if key == "depth":
            depth = _depth_capture(name, ds["depth"])
            pattern = depth["images"].replace("{camera}", depth["names"][0])
            key = "depth.images"
        else:
            pattern = ds[key]
        try:
            frames = discover_frames(pattern)
        except ValueError as exc:
            raise ValueError(f"dataset {name!r}, key {key!r}: {exc}") from None
        in_range, frames = select_frames(frames, ds.get("frames"), ds.get("stride", 1), name)
        template = ds.get("template")
    targets = _targets(name, ds, demo_dir)
    if kind != "demo":
        files = [(t.key, t.mesh) for t in targets.values()] + [("template", template)]
        for key, path in files:
            if path is not None and not Path(path).is_file():
                check_folder(Path(path).parent, f"dataset {name!r}: {key}")
                raise ValueError(
                    f"dataset {name!r}: {key} file {path!r} not found (looked in {Path(path).resolve().parent}); fix the '{key}:' path"
                )
    ref = str(ds.get("reference_frame", "first"))
    if ref == "first":
        ref = frames[0]
    if ref not in frames:
        same = [f for f in frames if f.isdigit() and ref.isdigit() and int(f) == int(ref)]
        hint = f" (did you mean {same[0]!r}? write it as it is in the file name, quoted)" if same else ""
        raise ValueError(
            f"dataset {name!r}: reference_frame {short(ref)} is not a frame{hint}; frames are {frames[0]!r} .. {frames[-1]!r} "
            f"({len(frames)} in all); use one of them or 'first'"
        )
    out = Dataset(name, kind, frames, pattern, targets, template, ref, ds.get("demo"), demo_dir,
                  capture={k: ds[k] for k in CONVERT_KEYS if ds.get(k) is not None}, depth=depth)
    out.warnings = [f"dataset {name!r}: {w}" for w in frame_gaps(in_range)]
    return out


#: the dataset keys that bring a capture's scans into the pipeline's frame (:func:`transplant.io.capture.convert`)
CONVERT_KEYS = ("crop", "unit", "up_axis")


def _check_capture_keys(name: str, ds: dict) -> None:
    """Refuse the capture keys a dataset of its kind cannot use (see :class:`transplant.settings.CaptureSettings`)."""
    if "demo" in ds and (ds.get("frames") is not None or ds.get("stride", 1) != 1):
        raise ValueError(f"dataset {name!r}: a demo dataset generates its frames; set demo.n_frames instead of frames/stride")
    given = [k for k in CONVERT_KEYS if ds.get(k) is not None]
    if given and ("animation" in ds or "demo" in ds):
        kind = "animation" if "animation" in ds else "demo"
        raise ValueError(
            f"dataset {name!r}: {', '.join(given)} apply to scans ('scans:' or 'depth:'), not to a{'n' if kind == 'animation' else ''} "
            f"{kind} dataset (its frames are used as they are); remove {'it' if len(given) == 1 else 'them'}"
        )
    crop = ds.get("crop")
    if crop is not None and not all(a < b for a, b in zip(*crop)):
        raise ValueError(
            f"config key datasets.{name}.crop = {short(crop)} is not a box: give [[x0, y0, z0], [x1, y1, z1]] with each "
            "lower bound below its upper bound"
        )


def select_frames(frames: list[str], first_last: list | None = None, stride: int = 1, name: str = "dataset") -> tuple[list[str], list[str]]:
    """The frames a dataset uses: those of its ``frames: [first, last]`` range, then every ``stride``-th.

    A bound is a frame name; with numbered frames it may also be a number,
    which need not be a frame itself (``[10, 200]`` keeps frames 10 to 200).

    Returns
    -------
    in_range : list of str
        The frames from first to last, both included.
    used : list of str
        Every ``stride``-th of them, from the first.

    Raises
    ------
    ValueError
        A bound that is not a frame (named frames), or a range with no frame.

    Examples
    --------
    >>> select_frames(["8", "9", "10", "11", "12"], [9, 12], 2)
    (['9', '10', '11', '12'], ['9', '11'])
    """
    in_range = list(frames)
    if first_last is not None:
        lo, hi = (str(b) for b in first_last)
        if all(f.isdigit() for f in frames) and lo.isdigit() and hi.isdigit():
            in_range = [f for f in frames if int(lo) <= int(f) <= int(hi)]
        else:
            for b in (lo, hi):
                if b not in frames:
                    raise ValueError(f"dataset {name!r}: frames bound {short(b)} is not a frame; frames are {frames[0]!r} .. {frames[-1]!r}")
            in_range = frames[frames.index(lo): frames.index(hi) + 1]
        if not in_range:
            raise ValueError(f"dataset {name!r}: frames {short(first_last)} holds none of the frames {frames[0]!r} .. {frames[-1]!r}; fix the range")
    return in_range, in_range[:: int(stride)]


def _depth_capture(name: str, spec: dict) -> dict:
    """The ``depth:`` entry of dataset ``name`` with its cameras' names, after checking the cameras file and the pattern."""
    from ..io.capture import load_cameras

    try:
        cameras = load_cameras(spec["cameras"])
    except ValueError as exc:
        raise ValueError(f"dataset {name!r}, key 'depth.cameras': {exc}") from None
    names = [c.name for c in cameras]
    for cam in names:
        if not re.fullmatch(r"[A-Za-z0-9_-][A-Za-z0-9_.-]{0,99}", cam):
            raise ValueError(
                f"dataset {name!r}: camera name {short(cam)} of {spec['cameras']} is not a safe file name; rename it in the "
                "cameras file (letters, digits, '_', '-', '.', not starting with '.')"
            )
    if len(names) > 1 and "{camera}" not in spec["images"]:
        raise ValueError(
            f"dataset {name!r}: key 'depth.images' = {short(spec['images'])} has no {{camera}} placeholder but {spec['cameras']} "
            f"holds {len(names)} cameras ({', '.join(names)}); write e.g. 'depth/{{camera}}/{{frame}}.png'"
        )
    return {"images": spec["images"], "cameras": spec["cameras"], "names": names}


def check_inputs(ds: Dataset) -> Dataset:
    """Check every input file of ``ds`` from its header and record the sizes.

    Runs when the workflow starts, so a bad, empty or changed frame stops the
    run before any job, and no job's outputs are lost to it. Demo datasets
    (generated by the workflow) are skipped.

    Raises
    ------
    ValueError
        Naming the dataset, the file and the fix.
    """
    if ds.kind == "demo":
        return ds
    import statistics

    from ..io.asset import read_asset
    from ..io.inputs import file_faces, target_geometry_problem, unreadable
    from ..geometry.mesh import check_target_mesh
    from ..geometry.pointcloud import sparse_frames

    try:
        for t in ds.targets.values():
            t.vertices = inspect_mesh(t.mesh, t.key)
            # seams, triangle soups, unused vertices and debris components
            # surface only in late jobs otherwise, under other names
            try:
                V, F = read_asset(t.mesh, attributes=False).mesh()  # welded along seams, as the jobs compute on it
            except OSError as exc:
                raise unreadable(t.mesh, exc, t.key) from None
            problem = target_geometry_problem(V, F, t.mesh)
            if problem:
                raise ValueError(f"{t.key}: {problem}")
            notes: list[str] = []
            check_target_mesh(V, F, t.mesh, seams="warn", warnings=notes)
            polygons = file_faces(t.mesh)
            if polygons is not None and polygons < len(F):
                notes.append(
                    f"target {t.mesh} holds quads or polygons of more than 3 sides ({polygons} faces read as {len(F)} "
                    "triangles); they are split into triangles, and the transplanted frames and exports are triangle meshes"
                )
            ds.warnings += [f"dataset {ds.name!r}: {note}" for note in notes]
        if ds.template:
            inspect_mesh(ds.template, "template")
        if ds.kind == "scans" and ds.depth is not None:
            from ..io.capture import load_cameras
            from ..io.inputs import inspect_depth_image

            cameras = load_cameras(ds.depth["cameras"])
            ds.sizes = {f: sum(inspect_depth_image(path, cam) for path, cam in zip(ds.inputs(f), cameras)) for f in ds.frames}
        elif ds.kind == "scans":
            ds.sizes = {f: inspect_points(ds.input(f)) for f in ds.frames}
        if ds.kind == "scans":
            counts = [ds.sizes[f] for f in ds.frames]
            for k in sparse_frames(counts, [ds.input(f) for f in ds.frames]):
                ds.warnings.append(
                    f"dataset {ds.name!r}: scan {ds.input(ds.frames[k])} has only {counts[k]} points, under a quarter "
                    f"of the median frame ({int(statistics.median(counts))}); the tracker prunes most template vertices "
                    "there and the frame can end off: check the scan or drop the frame"
                )
        else:
            ds.sizes = {f: inspect_mesh(ds.input(f), "animation frame") for f in ds.frames}
    except ValueError as exc:
        raise ValueError(f"dataset {ds.name!r}: {exc}") from None
    return ds


def with_defaults(base: dict, user: dict) -> dict:
    """The default config ``base`` (``config/config.yaml``) with the user's ``user`` on top.

    A user config with ``datasets:`` replaces the default datasets (the
    demo); every other section overrides the defaults key by key.
    """
    base = copy.deepcopy(base)
    if "datasets" in user:
        base["datasets"] = user["datasets"]
    for key, value in user.items():
        if key != "datasets":
            if isinstance(value, dict) and isinstance(base.get(key), dict):
                base[key] = {**base[key], **value}
            else:
                base[key] = value
    return base


def load(
    config: dict, schema_path: str | os.PathLike, results: str = "results", *, check_files: bool = True
) -> tuple[dict, dict[str, Dataset]]:
    """Validate the config and resolve all datasets (the workflow's entry point).

    With ``check_files`` every input file is checked by :func:`check_inputs`.
    """
    cfg = validate(config, schema_path)
    datasets = {name: resolve_dataset(name, ds, results) for name, ds in cfg["datasets"].items()}
    if check_files:
        for ds in datasets.values():
            check_inputs(ds)
    return cfg, datasets


def stage_params(cfg: dict, stage: str, drop: tuple[str, ...] = ("frames_per_job",)) -> dict:
    """The keyword arguments of one stage's algorithm, from the validated config."""
    return {k: v for k, v in cfg.get(stage, {}).items() if k not in drop}
