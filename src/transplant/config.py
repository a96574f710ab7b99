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

from .io import natural_key

#: Longest chain of dependent jobs the workflow creates (Snakemake's DAG
#: traversal recurses per job and fails on chains of ~500).
MAX_CHAIN = 200


def _path(err) -> str:
    return ".".join(str(p) for p in err.absolute_path) or "<top level>"


def _describe(err) -> str:
    where = _path(err)
    if err.validator == "additionalProperties":
        allowed = sorted(err.schema.get("properties", {}))
        extra = sorted(set(err.instance) - set(allowed)) if isinstance(err.instance, dict) else []
        keys = ", ".join(repr(k) for k in extra)
        return f"unknown config key {keys} in {where}; allowed keys there: {', '.join(allowed)}"
    if err.validator == "pattern" and "frame" in str(err.schema.get("pattern", "")):
        return f"config key {where} = {err.instance!r} has no {{frame}} placeholder; write e.g. 'scans/{{frame}}.ply'"
    if err.validator == "required":
        return f"config {where}: {err.message}"
    return f"config key {where} has bad value {err.instance!r}: {err.message}"


def _fill_defaults(schema: dict, data):
    """Insert schema defaults for missing keys, recursively (in place)."""
    if not isinstance(data, dict):
        return data
    props = schema.get("properties", {})
    for key, sub in props.items():
        if key not in data and "default" in sub:
            data[key] = copy.deepcopy(sub["default"])
        if key in data:
            _fill_defaults(sub, data[key])
    extra = schema.get("additionalProperties")
    if isinstance(extra, dict):
        for key, value in data.items():
            if key not in props:
                _fill_defaults(extra, value)
    return data


def load_schema(path: str | os.PathLike) -> dict:
    with open(path) as fh:
        return yaml.safe_load(fh)


def validate(config: dict, schema: dict) -> dict:
    """Validate ``config`` against ``schema`` and return a copy with defaults filled.

    Raises
    ------
    ValueError
        Listing every problem, each naming the key path (e.g.
        ``datasets.face.reference_frame``), the bad value and the fix.
    """
    import jsonschema

    cfg = copy.deepcopy(dict(config or {}))
    validator = jsonschema.Draft202012Validator(schema)
    errors = sorted(validator.iter_errors(cfg), key=lambda e: list(map(str, e.absolute_path)))
    if errors:
        raise ValueError("invalid configuration:\n  " + "\n  ".join(_describe(e) for e in errors))
    _fill_defaults(schema, cfg)
    for name, ds in cfg["datasets"].items():
        sources = [k for k in ("scans", "animation", "demo") if k in ds]
        if len(sources) != 1:
            raise ValueError(
                f"dataset {name!r} must give exactly one of 'scans', 'animation' or 'demo' (it gives "
                f"{', '.join(sources) or 'none'}); e.g. scans: 'path/to/scan_{{frame}}.ply'"
            )
        if "demo" not in ds and "target" not in ds:
            raise ValueError(f"dataset {name!r} has no 'target:'; give the mesh that receives the animation")
        if "animation" in ds and "template" in ds:
            raise ValueError(f"dataset {name!r}: 'template' is only used with 'scans' (an animation is its own template); remove it")
        if not re.fullmatch(r"[A-Za-z0-9_.-]+", name):
            raise ValueError(f"dataset name {name!r} may only contain letters, digits, '_', '-' and '.'")
    return cfg


def discover_frames(pattern: str) -> list[str]:
    """Frame names matched by a ``{frame}`` path pattern, in natural order.

    Parameters
    ----------
    pattern : str
        e.g. ``"scans/frame_{frame}.ply"``. Relative to the working directory.

    Raises
    ------
    ValueError
        When nothing matches (naming the pattern and the directory searched).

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
        where = Path(head).parent if head else Path(".")
        raise ValueError(
            f"pattern {pattern!r} matched no files (searched {Path(where).resolve()}); check the path, "
            "which is relative to the directory snakemake runs in"
        )
    return sorted(frames, key=natural_key)


def chunks(frames: list[str], per_job: int, *, chained: bool = False) -> list[list[str]]:
    """Split frames into consecutive jobs of ``per_job`` frames.

    With ``chained=True`` (each job depends on the previous one), the job size
    grows so that at most :data:`MAX_CHAIN` jobs are chained.
    """
    size = max(1, int(per_job))
    if chained:
        size = max(size, math.ceil(len(frames) / MAX_CHAIN))
    return [frames[i : i + size] for i in range(0, len(frames), size)]


def demo_frame_names(n_frames: int) -> list[str]:
    """Frame names written by the demo generator (``000``, ``001``, ...)."""
    width = max(3, len(str(n_frames - 1)))
    return [f"{i:0{width}d}" for i in range(n_frames)]


@dataclass
class Dataset:
    """A resolved dataset: where its inputs are and which frames it has."""

    name: str
    kind: str  # {'scans', 'animation', 'demo'}
    frames: list[str]
    pattern: str  # per-frame input pattern with {frame}
    target: str
    template: str | None
    reference: str
    transform: list | None
    demo: dict | None = None
    demo_dir: str | None = None
    extra: dict = field(default_factory=dict)

    def input(self, frame: str) -> str:
        return self.pattern.replace("{frame}", frame)


def resolve_dataset(name: str, ds: dict, results: str = "results") -> Dataset:
    """Turn one validated dataset entry into a :class:`Dataset`.

    Raises
    ------
    ValueError
        No frames, missing target/template file, or a reference frame that is
        not among the frames.
    """
    if "demo" in ds:
        demo_dir = f"{results}/{name}/data"
        frames = demo_frame_names(int(ds["demo"]["n_frames"]))
        kind, pattern, target, template = "demo", f"{demo_dir}/scans/{{frame}}.ply", f"{demo_dir}/target.ply", None
    else:
        demo_dir = None
        kind = "scans" if "scans" in ds else "animation"
        pattern = ds[kind]
        try:
            frames = discover_frames(pattern)
        except ValueError as exc:
            raise ValueError(f"dataset {name!r}, key {kind!r}: {exc}") from None
        target, template = ds["target"], ds.get("template")
        for key, path in (("target", target), ("template", template)):
            if path is not None and not Path(path).is_file():
                raise ValueError(
                    f"dataset {name!r}: {key} file {path!r} not found (looked in {Path(path).resolve().parent}); fix the '{key}:' path"
                )
    ref = str(ds.get("reference_frame", "first"))
    if ref == "first":
        ref = frames[0]
    if ref not in frames:
        raise ValueError(
            f"dataset {name!r}: reference_frame {ref!r} is not a frame; frames are {frames[0]!r} .. {frames[-1]!r} "
            f"({len(frames)} in all); use one of them or 'first'"
        )
    return Dataset(name, kind, frames, pattern, target, template, ref, ds.get("target_transform"), ds.get("demo"), demo_dir)


def load(config: dict, schema_path: str | os.PathLike, results: str = "results") -> tuple[dict, dict[str, Dataset]]:
    """Validate the config and resolve all datasets (the workflow's entry point)."""
    cfg = validate(config, load_schema(schema_path))
    datasets = {name: resolve_dataset(name, ds, results) for name, ds in cfg["datasets"].items()}
    return cfg, datasets


def stage_params(cfg: dict, stage: str, drop: tuple[str, ...] = ("frames_per_job",)) -> dict:
    """The keyword arguments of one stage's algorithm, from the validated config."""
    return {k: v for k, v in cfg.get(stage, {}).items() if k not in drop}
