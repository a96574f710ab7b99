# Configuration, frame discovery and the chunk table: everything the rules look up.
#
# Every rule is one wildcard rule per stage. `{dataset}` names a dataset of the
# config, `{chunk}` a run of consecutive frames ("000-009", or "007" for a
# single frame) of one stage; the frames of a chunk come from CHUNKS, built
# here once, through input functions. A chunk job writes its frames into the
# directory results/{dataset}/{stage}/{chunk}/ and its per-frame metrics to
# results/{dataset}/metrics/{stage}/{chunk}.csv.
import json
import re
import shlex
import sys
from pathlib import Path

import yaml
from snakemake.exceptions import WorkflowError

from transplant import config as tconfig


def _merged_config(user):
    """Defaults from config/config.yaml; a user config with `datasets:` replaces the demo."""
    with open(Path(workflow.basedir) / "config" / "config.yaml") as fh:
        base = yaml.safe_load(fh)
    if "datasets" in user:
        base["datasets"] = user["datasets"]
    for key, value in user.items():
        if key != "datasets":
            if isinstance(value, dict) and isinstance(base.get(key), dict):
                base[key] = {**base[key], **value}
            else:
                base[key] = value
    return base


try:
    CFG, DATASETS = tconfig.load(
        _merged_config(dict(config)), Path(workflow.basedir) / "workflow" / "schemas" / "config.schema.yaml"
    )
except ValueError as exc:
    raise WorkflowError(str(exc)) from None

for _ds in DATASETS.values():
    for _warning in _ds.warnings:
        print(f"warning: {_warning}", file=sys.stderr)

# The package, run by the interpreter this workflow runs under: works without
# an activated environment and whatever PATH holds.
TRANSPLANT = f"{shlex.quote(sys.executable)} -m transplant.cli"

# Threads of the jobs on the critical path (the tracking chain, the target's
# HRBF, the registration) for the compiled HRBF kernel; fan-out jobs use one.
# (`workflow.cores` is not a number when a cluster executor schedules the jobs)
CHAIN_THREADS = max(1, min(4, workflow.cores if isinstance(workflow.cores, int) else 4))


def chunk_name(frames):
    return frames[0] if len(frames) == 1 else f"{frames[0]}-{frames[-1]}"


def _table(frames, stage, chained=False):
    per_job = tconfig.frames_per_job(CFG[stage]["frames_per_job"], len(frames), stage)
    table = {}
    for part in tconfig.chunks(frames, per_job, chained=chained):
        name = chunk_name(part)
        if name in table:
            raise WorkflowError(f"frames {part[0]!r} .. {part[-1]!r} give a chunk name that is not unique; rename the frames")
        table[name] = part
    return table


#: (dataset, stage) -> {chunk name: [frames]} for the per-frame stages
CHUNKS = {}
for _name, _ds in DATASETS.items():
    if _ds.kind != "animation":
        CHUNKS[_name, "hrbf"] = _table(_ds.frames, "hrbf")
        CHUNKS[_name, "track"] = _table(_ds.frames, "track", chained=True)
    CHUNKS[_name, "retarget"] = _table(_ds.frames, "retarget")
    CHUNKS[_name, "transplant"] = _table(_ds.frames, "transplant")

#: (dataset, stage) -> {frame: chunk name}
CHUNK_OF = {key: {f: c for c, fs in table.items() for f in fs} for key, table in CHUNKS.items()}


def _alternatives(names):
    names = sorted(set(names), key=len, reverse=True)
    return "|".join(re.escape(n) for n in names) if names else "(?!)"


wildcard_constraints:
    dataset=_alternatives(DATASETS),
    chunk=_alternatives(c for table in CHUNKS.values() for c in table),


def names_of(kind):
    return [n for n, ds in DATASETS.items() if ds.kind in kind]


def frames_of(w, stage):
    """The frames of chunk `w.chunk` of `stage` for dataset `w.dataset`."""
    try:
        return CHUNKS[w.dataset, stage][w.chunk]
    except KeyError:
        raise WorkflowError(
            f"{w.chunk!r} is not a chunk of stage {stage!r} of dataset {w.dataset!r}; "
            f"its chunks are {', '.join(CHUNKS.get((w.dataset, stage), {})) or 'none'}"
        ) from None


def res(ds, *parts):
    return "/".join(["results", ds, *parts])


EXT = {"hrbf": "npz", "track": "ply", "retarget": "ply", "transplant": "ply"}


def frame_file(ds, stage, frame):
    """Where `stage` writes `frame`: inside its chunk's directory."""
    return res(ds, stage, CHUNK_OF[ds, stage][frame], f"{frame}.{EXT[stage]}")


def chunk_dirs(ds, stage, frames):
    """The chunk directories of `stage` that hold `frames` (each once, in order)."""
    seen = dict.fromkeys(CHUNK_OF[ds, stage][f] for f in frames)
    return [res(ds, stage, c) for c in seen]


def raw_inputs(ds, frames):
    """The user's files of `frames` (or the generated demo scans): every
    per-frame stage depends on them, so a changed input file is always seen
    even when an intermediate result has been deleted."""
    d = DATASETS[ds]
    if d.kind == "demo":
        return [f"{d.demo_dir}/scans"]
    return [d.input(f) for f in frames]


def tracked(ds, frame):
    """The animated source mesh of `frame`: the given animation's file, or the tracked frame."""
    d = DATASETS[ds]
    return d.input(frame) if d.kind == "animation" else frame_file(ds, "track", frame)


def tracked_deps(ds, frames):
    d = DATASETS[ds]
    return [d.input(f) for f in frames] if d.kind == "animation" else chunk_dirs(ds, "track", frames)


def source_mesh(ds):
    """The source's mesh in the reference pose's connectivity: template or the animation's reference frame."""
    d = DATASETS[ds]
    return d.input(d.reference) if d.kind == "animation" else res(ds, "template.ply")


def params_json(stage, **extra):
    """The stage's algorithm settings as one JSON string."""
    return json.dumps({**tconfig.stage_params(CFG, stage), **extra})


def log(stage, name="{chunk}"):
    return f"logs/{{dataset}}/{stage}/{name}.log"


def bench(stage, name="{chunk}"):
    return f"benchmarks/{{dataset}}/{stage}/{name}.tsv"


def stage_files(ds, kind):
    """Every benchmark TSV or metrics CSV the current run's jobs of `ds` write (kind: 'benchmarks' or 'metrics')."""
    d = DATASETS[ds]
    per_chunk = ["retarget", "transplant"] if d.kind == "animation" else ["hrbf", "track", "retarget", "transplant"]
    if kind == "metrics":
        return [res(ds, "metrics", st, f"{c}.csv") for st in per_chunk for c in CHUNKS[ds, st]]
    out = [f"benchmarks/{ds}/{st}/{c}.tsv" for st in per_chunk for c in CHUNKS[ds, st]]
    once = {"hrbf_target": "target", "register": "reference", "bind": "binding"}
    if d.kind != "animation":
        once["template"] = "template"
    if d.kind == "demo":
        once["demo"] = "data"
    return out + [f"benchmarks/{ds}/{st}/{name}.tsv" for st, name in once.items()]


def all_outputs():
    out = []
    for name in DATASETS:
        out += chunk_dirs(name, "transplant", DATASETS[name].frames)
        out += [res(name, "report", "table1.md"), res(name, "report", "table1.csv")]
    return out


# --- resources from the data size ---------------------------------------------------------
# Per-frame costs measured on this machine by bench/ (see the README's "On a
# cluster"), with a safety factor: a job gets `runtime` minutes and `mem_mb`
# megabytes for its chunk's frames. A retried job (--retries) gets more.
SAFETY = 3.0
STARTUP_S = 10.0  # interpreter, imports, reading the inputs


def _points(ds, frames):
    """Scan points of the largest frame among `frames` (from the file headers; the demo's estimated)."""
    d = DATASETS[ds]
    if d.kind == "demo":
        return int(2 * d.demo.get("source_vertices", 3000) * d.demo.get("cameras", 2))
    return max((d.sizes.get(f, 0) for f in frames), default=0)


def _source_vertices(ds):
    d = DATASETS[ds]
    if d.kind == "animation":
        return max(d.sizes.values(), default=0)
    if d.kind == "demo":
        return int(d.demo.get("source_vertices", 3000))
    return int(CFG["template"]["target_vertices"])


def _target_vertices(ds):
    d = DATASETS[ds]
    if d.kind == "demo":
        return int(d.demo.get("source_vertices", 3000) * d.demo.get("target_factor", 3.0))
    return int(d.target_vertices or 0)


#: stage -> (seconds, MB) of a job as functions of (points, source vertices,
#: target vertices, frames). Seconds per frame from the demo and the
#: 1000-frame bench on 2 loaded cores (reading and writing included): HRBF
#: 1.25 s at 16K points, tracking 0.55 s at 2856 vertices, retargeting 16 ms
#: at 3000 vertices, transfer 60 ms at 9000 target vertices; memory from the
#: jobs' max_rss (230-330 MB on the demo).
COST = {
    "hrbf": (lambda p, vs, vt, n: n * 5e-5 * p, lambda p, vs, vt, n: 300 + 2e-3 * p),
    "template": (lambda p, vs, vt, n: 2e-4 * p + 2e-3 * vs, lambda p, vs, vt, n: 400 + 5e-3 * p),
    "track": (lambda p, vs, vt, n: n * (5e-5 * vs + 1e-5 * p), lambda p, vs, vt, n: 400 + 2e-2 * vs + 1e-3 * n * p),
    "hrbf_target": (lambda p, vs, vt, n: 2e-5 * vt, lambda p, vs, vt, n: 300 + 5e-3 * vt),
    "register": (lambda p, vs, vt, n: 3e-4 * (vs + vt), lambda p, vs, vt, n: 500 + 2e-2 * (vs + vt)),
    "retarget": (lambda p, vs, vt, n: n * (0.01 + 1e-6 * vs), lambda p, vs, vt, n: 300 + 1e-2 * vs),
    "bind": (lambda p, vs, vt, n: 2e-6 * vt, lambda p, vs, vt, n: 300 + 5e-3 * vt),
    "transplant": (lambda p, vs, vt, n: n * (0.02 + 1e-6 * vt), lambda p, vs, vt, n: 300 + 1e-2 * vt),
}


def _frames_of_job(w, stage):
    if stage in ("hrbf", "track", "retarget", "transplant"):
        return frames_of(w, stage)
    return DATASETS[w.dataset].frames[:1]


def runtime(stage):
    """`runtime` (minutes) of a job of `stage`, from its data size."""

    def f(wildcards, attempt):
        frames = _frames_of_job(wildcards, stage)
        args = (_points(wildcards.dataset, frames), _source_vertices(wildcards.dataset), _target_vertices(wildcards.dataset), len(frames))
        return max(1, int(-(-(STARTUP_S + SAFETY * COST[stage][0](*args)) * attempt // 60)))

    return f


def mem_mb(stage):
    """`mem_mb` of a job of `stage`, from its data size."""

    def f(wildcards, attempt):
        frames = _frames_of_job(wildcards, stage)
        args = (_points(wildcards.dataset, frames), _source_vertices(wildcards.dataset), _target_vertices(wildcards.dataset), len(frames))
        return int(COST[stage][1](*args) * attempt)

    return f
