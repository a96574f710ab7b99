# Configuration, frame discovery and the chunk table: everything the rules look up.
#
# Every rule is one wildcard rule per stage. `{dataset}` names a dataset of the
# config, `{target}` one of its targets, `{chunk}` a run of consecutive frames
# ("000-009", or "007" for a single frame) of one stage; the frames of a chunk
# come from CHUNKS, built here once, through input functions. Reconstruction
# (hrbf, template, track) runs once per dataset: a chunk job writes its frames
# into results/{dataset}/{stage}/{chunk}/ and its per-frame metrics to
# results/{dataset}/metrics/{stage}/{chunk}.csv. The stages after it run once
# per target, one level down: results/{dataset}/{target}/{stage}/{chunk}/ and
# results/{dataset}/{target}/metrics/{stage}/{chunk}.csv; logs and benchmarks
# mirror that.
#
# The user's input files count by content: each has a stamp
# results/{dataset}/.inputs/{kind}/{name}.sha256 (transplant.cli.manifest),
# refreshed here when the workflow starts; the rules depend on the stamps and
# on the files themselves only as `ancient`. Every value on a job's command
# line is passed as `--name=value` (`opt`), so none is read as an option.
import json
import posixpath
import re
import shlex
import sys
from pathlib import Path

from snakemake.exceptions import WorkflowError

from transplant.cli import config as tconfig
from transplant.cli import configfile, manifest


# The default config. Snakemake merges the files given to --configfile and the --config pairs over it,
# key by key at every level, as it read them; `_run_config` makes good what that merge cannot do.
configfile: Path(workflow.basedir) / "config" / "config.yaml"


def _user_config():
    """The files given to --configfile, read by transplant.cli.configfile (YAML 1.2 scalars, bounded aliases), then --config."""
    settings = workflow.config_settings
    if not settings.configfiles:
        return dict(config)
    return configfile.user_config(settings.configfiles, settings.config)


def _run_config():
    """`config` with the user's values as transplant.cli.configfile reads them, and a user's `datasets:` in place of the
    default ones (the demo) instead of merged with them (workflow/README.md, "The config")."""
    user = _user_config()
    if "datasets" in user:
        config["datasets"] = user["datasets"]
    return configfile.merge(config, user)


def frame_stamps(d, frame):
    """(file, its content stamp) of every input file of `frame` of dataset `d`: its scan or mesh, or a depth
    capture's image of each camera (stamps `frames/{frame}` and `depth/{camera}/{frame}`)."""
    if d.depth is None:
        return [(d.input(frame), manifest.stamp_path("results", d.name, "frames", frame))]
    return [(path, manifest.stamp_path("results", d.name, "depth", f"{cam}/{frame}")) for cam, path in zip(d.depth["names"], d.inputs(frame))]


def _refresh_stamps(d):
    """Bring the content stamps of dataset `d`'s input files up to date (transplant.cli.manifest)."""
    if d.kind == "demo":
        return
    for f in d.frames:
        for path, stamp in frame_stamps(d, f):
            manifest.refresh(path, stamp)
    if d.depth is not None:
        manifest.refresh(d.depth["cameras"], manifest.stamp_path("results", d.name, "depth", "cameras"))
    for t in d.targets.values():
        manifest.refresh(t.mesh, manifest.stamp_path("results", d.name, "targets", t.name))
    if d.template:
        manifest.refresh(d.template, manifest.stamp_path("results", d.name, "template", "template"))


try:
    # the problems listed by transplant.cli.config.check, the defaults filled by snakemake.utils.validate(set_default=True)
    CFG, DATASETS = tconfig.load(_run_config(), Path(workflow.basedir) / "workflow" / "schemas" / "config.schema.yaml")
    for _ds in DATASETS.values():
        _refresh_stamps(_ds)
except ValueError as exc:
    raise WorkflowError(str(exc)) from None

for _ds in DATASETS.values():
    for _warning in _ds.warnings:
        print(f"warning: {_warning}", file=sys.stderr)


def _benchmark_writer(write):
    """Snakemake's benchmark writer `write`, writing into a new file renamed onto the benchmark's path
    (transplant.io.meshio.atomic_path): a link planted where a benchmark TSV goes is replaced, not written through."""
    from transplant.io.meshio import atomic_path

    def write_benchmark_records(records, path, extended_fmt):
        with atomic_path(path) as tmp:
            write(records, tmp, extended_fmt)

    write_benchmark_records.replaces_links = True
    return write_benchmark_records


import snakemake.benchmark

if not getattr(snakemake.benchmark.write_benchmark_records, "replaces_links", False):
    snakemake.benchmark.write_benchmark_records = _benchmark_writer(snakemake.benchmark.write_benchmark_records)


def opt(name, values):
    """`name=value` for each of `values` (one value or a list), each shell-quoted.

    With the `=` form the command's parser takes every value as the option's
    argument, so a value that starts with `-` is never read as an option.
    """
    if isinstance(values, (str, int, float)):
        values = [values]
    return " ".join(shlex.quote(f"{name}={v}") for v in values)


# The package, run by the interpreter this workflow runs under: works without
# an activated environment and whatever PATH holds.
PYTHON = shlex.quote(sys.executable)
TRANSPLANT = f"{PYTHON} -m transplant.cli"

# Threads of the jobs on the critical path (the tracking chain, the target's
# HRBF, the registration) for the compiled HRBF kernel; fan-out jobs use one.
# (`workflow.cores` is not a number when a cluster executor schedules the jobs)
CHAIN_THREADS = max(1, min(4, workflow.cores if isinstance(workflow.cores, int) else 4))


def chunk_name(frames):
    return frames[0] if len(frames) == 1 else f"{frames[0]}-{frames[-1]}"


def _table(frames, stage):
    chained = stage in tconfig.CHAINED_STAGES
    per_job = tconfig.frames_per_job(CFG[stage]["frames_per_job"], len(frames), stage, jobs=CFG["parallel_jobs"])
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
        if _ds.converted:  # the capture stage reads the frames the hrbf job of the same chunk fits
            CHUNKS[_name, "capture"] = CHUNKS[_name, "hrbf"]
        CHUNKS[_name, "track"] = _table(_ds.frames, "track")
    CHUNKS[_name, "retarget"] = _table(_ds.frames, "retarget")
    CHUNKS[_name, "transplant"] = _table(_ds.frames, "transplant")

#: (dataset, stage) -> {frame: chunk name}
CHUNK_OF = {key: {f: c for c, fs in table.items() for f in fs} for key, table in CHUNKS.items()}


def _alternatives(names):
    names = sorted(set(names), key=len, reverse=True)
    return "|".join(re.escape(n) for n in names) if names else "(?!)"


wildcard_constraints:
    dataset=_alternatives(DATASETS),
    target=_alternatives(t for ds in DATASETS.values() for t in ds.targets),
    chunk=_alternatives(c for table in CHUNKS.values() for c in table),

#: stages that run once per target, below results/{dataset}/{target}/
PER_TARGET = ("hrbf_target", "register", "retarget", "bind", "transplant", "evaluate")


class TargetWildcards:
    """The wildcards of a (dataset, target) pair, for the input functions outside a rule of that target."""

    def __init__(self, dataset, target):
        self.dataset, self.target = dataset, target


def target_input(w):
    """The input files of target `w.target`: its mesh (by content: its stamp), or for a demo target what writes it."""
    d, t = DATASETS[w.dataset], target_of(w)
    if d.kind == "demo":
        return [f"{d.demo_dir}/targets"] if t.name != "target" else [t.mesh]
    return [ancient(t.mesh), manifest.stamp_path("results", d.name, "targets", t.name)]


def mirror_arg(w):
    """`--mirror` when target `w.target`'s transform reflects (a mirrored target, `tconfig.split_mirror`), else ''."""
    T = target_of(w).transform
    return "--mirror" if T is not None and tconfig.split_mirror(T)[1] else ""


def target_transform(w):
    """Target `w.target`'s transform without its mirror (`tconfig.split_mirror`), as a list, or None."""
    T = target_of(w).transform
    return None if T is None else tconfig.split_mirror(T)[0].tolist()


def target_of(w):
    """The config's target `w.target` of dataset `w.dataset`."""
    try:
        return DATASETS[w.dataset].targets[w.target]
    except KeyError:
        raise WorkflowError(
            f"{w.target!r} is not a target of dataset {w.dataset!r}; its targets are {', '.join(DATASETS[w.dataset].targets)}"
        ) from None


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
    """A path of the dataset's results: results/{ds}/... (the parts are names, never absolute: joined with '/')."""
    return posixpath.join("results", ds, *parts)


def tres(ds, target, *parts):
    """A path of one target's results: results/{ds}/{target}/..."""
    return res(ds, target, *parts)


EXT = {"capture": "ply", "hrbf": "npz", "track": "ply", "retarget": "ply", "transplant": "ply"}


def _stage_dir(ds, stage, target):
    if stage in PER_TARGET:
        if target is None:
            raise WorkflowError(f"stage {stage!r} runs per target: name the target")
        return [ds, target, stage]
    return [ds, stage]


def frame_file(ds, stage, frame, target=None):
    """Where `stage` writes `frame`: inside its chunk's directory (below the target's for per-target stages)."""
    return posixpath.join("results", *_stage_dir(ds, stage, target), CHUNK_OF[ds, stage][frame], f"{frame}.{EXT[stage]}")


def chunk_dirs(ds, stage, frames, target=None):
    """The chunk directories of `stage` that hold `frames` (each once, in order)."""
    seen = dict.fromkeys(CHUNK_OF[ds, stage][f] for f in frames)
    return [posixpath.join("results", *_stage_dir(ds, stage, target), c) for c in seen]


def raw_inputs(ds, frames):
    """The user's files of `frames` (or the generated demo scans): every
    per-frame stage depends on them, so a changed input file is always seen
    even when an intermediate result has been deleted. A file counts by its
    content: the rules depend on its stamp (`transplant.cli.manifest`), and on
    the file itself only as `ancient` (it must exist; its time stamp does
    not count)."""
    d = DATASETS[ds]
    if d.kind == "demo":
        return [f"{d.demo_dir}/depth" if d.depth else f"{d.demo_dir}/scans"]
    pairs = [pair for f in frames for pair in frame_stamps(d, f)]
    cameras = [ancient(d.depth["cameras"]), manifest.stamp_path("results", ds, "depth", "cameras")] if d.depth else []
    return [ancient(path) for path, _ in pairs] + [stamp for _, stamp in pairs] + cameras


def scan_file(ds, frame):
    """The scan the jobs read for `frame`: the capture stage's (converted or fused) scan, or the input file itself."""
    d = DATASETS[ds]
    return frame_file(ds, "capture", frame) if d.converted else d.input(frame)


def scan_deps(ds, frames):
    """What `scan_file` of `frames` depends on, as input files."""
    d = DATASETS[ds]
    return chunk_dirs(ds, "capture", frames) if d.converted else raw_inputs(ds, frames)


def template_inputs(ds):
    """The given template of `ds` and its stamp ([] when the template is reconstructed)."""
    d = DATASETS[ds]
    return [ancient(d.template), manifest.stamp_path("results", ds, "template", "template")] if d.template else []


def tracked(ds, frame):
    """The animated source mesh of `frame`: the given animation's file, or the tracked frame."""
    d = DATASETS[ds]
    return d.input(frame) if d.kind == "animation" else frame_file(ds, "track", frame)


def tracked_deps(ds, frames):
    d = DATASETS[ds]
    return raw_inputs(ds, frames) if d.kind == "animation" else chunk_dirs(ds, "track", frames)


def source_mesh(ds):
    """The source's mesh in the reference pose's connectivity: template or the animation's reference frame."""
    d = DATASETS[ds]
    return d.input(d.reference) if d.kind == "animation" else res(ds, "template.ply")


def source_deps(ds):
    """What `source_mesh(ds)` depends on, as input files."""
    d = DATASETS[ds]
    return raw_inputs(ds, [d.reference]) if d.kind == "animation" else [res(ds, "template.ply")]


def params_json(stage, **extra):
    """The stage's algorithm settings as one JSON string."""
    return json.dumps({**tconfig.stage_params(CFG, stage), **extra})


def _level(stage):
    return "{dataset}/{target}" if stage in PER_TARGET else "{dataset}"


def log(stage, name="{chunk}"):
    return f"logs/{_level(stage)}/{stage}/{name}.log"


def bench(stage, name="{chunk}"):
    return f"benchmarks/{_level(stage)}/{stage}/{name}.tsv"


def stage_files(ds, kind, target=None):
    """Every benchmark TSV or metrics CSV the current run's jobs of `ds` write (kind: 'benchmarks' or 'metrics').

    Without `target`: the reconstruction's (shared by every target); with it: that target's jobs'.
    """
    d = DATASETS[ds]
    if target is None:
        per_chunk = [] if d.kind == "animation" else ["capture", "hrbf", "track"] if d.converted else ["hrbf", "track"]
        once = {} if d.kind == "animation" else {"template": "template"}
        if d.kind == "demo":
            once["demo"] = "data"
        top = ["results", ds, "metrics"], ["benchmarks", ds]
    else:
        per_chunk = ["retarget", "transplant"]
        once = {"hrbf_target": "target", "register": "reference", "bind": "binding"}
        top = ["results", ds, target, "metrics"], ["benchmarks", ds, target]
    if kind == "metrics":
        return [posixpath.join(*top[0], st, f"{c}.csv") for st in per_chunk for c in CHUNKS[ds, st]]
    out = [posixpath.join(*top[1], st, f"{c}.tsv") for st in per_chunk for c in CHUNKS[ds, st]]
    return out + [posixpath.join(*top[1], st, f"{name}.tsv") for st, name in once.items()]


#: the stages that have a target (`snakemake stage_track`, ..., in workflow/rules/targets.smk), in run order
STAGE_TARGETS = ("hrbf", "template", "track", "register", "retarget", "transplant", "export", "report")


def stage_outputs(stage):
    """Every dataset's outputs of `stage` (one of STAGE_TARGETS): what its target rule asks for.

    A stage a dataset does not run (the reconstruction of an `animation:`
    dataset) adds nothing for it. `hrbf` holds the targets' fits too.
    """
    out = []
    for name, d in DATASETS.items():
        reconstructed = d.kind != "animation"
        if stage == "hrbf":
            out += chunk_dirs(name, "hrbf", d.frames) if reconstructed else []
            out += [tres(name, t, "hrbf", "target.npz") for t in d.targets]
        elif stage == "template":
            out += [res(name, "template.ply")] if reconstructed else []
        elif stage == "track":
            out += chunk_dirs(name, "track", d.frames) if reconstructed else []
        elif stage == "register":
            out += [tres(name, t, "register", "reference.ply") for t in d.targets]
        elif stage in ("retarget", "transplant"):
            out += [x for t in d.targets for x in chunk_dirs(name, stage, d.frames, t)]
        elif stage == "export":
            out += export_dirs(name)  # workflow/rules/export.smk
        elif stage == "report":
            out += [res(name, "report", f) for f in ("table1.md", "table1.csv", "index.html", "viewer.html")]
        else:
            raise WorkflowError(f"{stage!r} is not a stage with a target rule; those are {', '.join(STAGE_TARGETS)}")
    return out


def all_outputs():
    """What the default target `all` asks for: the transplanted frames, the animation files and the report."""
    return [f for stage in ("transplant", "export", "report") for f in stage_outputs(stage)]


# --- resources from the data size ---------------------------------------------------------
# The formulas are transplant.cli.resources's (one place for every rule); the
# sizes come from the chunk table and the inputs' headers.
from transplant.cli import resources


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


def _target_vertices(ds, target=None):
    """Vertices of `target` (the largest target without one)."""
    d = DATASETS[ds]
    if d.kind == "demo":
        factors = {"target": d.demo.get("target_factor", 3.0), **(d.demo.get("extra_targets") or {})}
        factor = factors[target] if target is not None else max(factors.values())
        return int(d.demo.get("source_vertices", 3000) * factor)
    if target is not None:
        return int(d.targets[target].vertices or 0)
    return max(int(t.vertices or 0) for t in d.targets.values())


def _frames_of_job(w, stage):
    if stage in ("capture", "hrbf", "track", "retarget", "transplant"):
        return frames_of(w, stage)
    if stage in ("export", "evaluate", "demo", "report"):
        return DATASETS[w.dataset].frames
    return DATASETS[w.dataset].frames[:1]


def job_size(w, stage):
    """The `transplant.cli.resources.Size` of the job of `stage` with wildcards `w`."""
    frames = _frames_of_job(w, stage)
    target = getattr(w, "target", None)
    if stage == "export" and target == "source":
        vt = 0
    else:
        vt = _target_vertices(w.dataset, target if target != "source" else None)
    return resources.Size(_points(w.dataset, frames), _source_vertices(w.dataset), vt, len(frames), len(DATASETS[w.dataset].targets))


def runtime(stage):
    """`runtime` (minutes) of a job of `stage`, from its data size."""
    return lambda wildcards, attempt: resources.runtime(stage, job_size(wildcards, stage), attempt)


def mem_mb(stage):
    """`mem_mb` of a job of `stage`, from its data size."""
    return lambda wildcards, attempt: resources.mem_mb(stage, job_size(wildcards, stage), attempt)
