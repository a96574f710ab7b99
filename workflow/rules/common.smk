# Configuration, frame discovery and chunking: everything the rules look up.
import json
import shlex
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


# Threads of the jobs on the critical path (the tracking chain, the target's
# HRBF, the registration) for the compiled HRBF kernel; fan-out jobs use one.
CHAIN_THREADS = max(1, min(4, workflow.cores))


def params_json(stage, **extra):
    """The stage's algorithm settings, quoted for the command line."""
    return shlex.quote(json.dumps({**tconfig.stage_params(CFG, stage), **extra}))


def chunk_name(frames):
    return frames[0] if len(frames) == 1 else f"{frames[0]}-{frames[-1]}"


def res(ds, *parts):
    return "/".join(["results", ds, *parts])


def log(ds, stage, name):
    return f"logs/{ds}/{stage}/{name}.log"


def bench(ds, stage, name):
    return f"benchmarks/{ds}/{stage}/{name}.tsv"


def tracked(ds, frame):
    return res(ds, "track", f"{frame}.ply")


def all_outputs():
    out = []
    for name, ds in DATASETS.items():
        out += [res(name, "transplant", f"{f}.ply") for f in ds.frames]
        out += [res(name, "report", "table1.md"), res(name, "report", "table1.csv")]
    return out
