"""The per-stage settings objects are the one source of truth: the config
schema and the algorithms' keyword defaults must agree with them."""

import dataclasses
import inspect
from pathlib import Path

import pytest
import yaml

from transplant import settings

SCHEMA = yaml.safe_load((Path(__file__).resolve().parents[1] / "workflow" / "schemas" / "config.schema.yaml").read_text())


def _schema_section(stage):
    if stage == "demo":
        return SCHEMA["properties"]["datasets"]["additionalProperties"]["properties"]["demo"]
    return SCHEMA["properties"][stage]


@pytest.mark.parametrize("stage", sorted(settings.STAGES))
def test_schema_section_is_the_settings_class(stage):
    cls = settings.STAGES[stage]
    section = _schema_section(stage)
    assert section["properties"] == settings.schema_section(cls)
    assert section["description"].strip() == inspect.getdoc(cls)


def _algorithms():
    from transplant.demo import make_demo, write_demo
    from transplant.export import export_animation
    from transplant.hrbf import HRBF
    from transplant.register import register
    from transplant.template import build_template
    from transplant.track import Tracker
    from transplant.transfer import TargetTransfer

    return {
        "demo": [make_demo, write_demo], "hrbf": [HRBF.fit], "template": [build_template], "track": [Tracker],
        "register": [register], "transplant": [TargetTransfer], "retarget": [],
        "export": [export_animation],
    }


#: (stage, key): why the algorithm's own default differs from the workflow's
DIFFERENT_ON_PURPOSE = {
    ("template", "target_vertices"): "build_template's None leaves the size to edge_length; the workflow always sets one of them",
}


@pytest.mark.parametrize("stage", sorted(settings.STAGES))
def test_algorithm_keyword_defaults_agree(stage):
    cls = settings.STAGES[stage]
    funcs = _algorithms()[stage]
    seen = set()
    for func in funcs:
        params = inspect.signature(func).parameters
        for f in dataclasses.fields(cls):
            if f.name in params and (stage, f.name) not in DIFFERENT_ON_PURPOSE:
                seen.add(f.name)
                default = settings.default_of(f)
                # a tuple in a signature is the config's list
                theirs = list(params[f.name].default) if isinstance(params[f.name].default, tuple) else params[f.name].default
                assert theirs == default, f"{func.__qualname__}({f.name}=...) defaults to {theirs!r}, the settings to {default!r}"
    # every algorithm setting reaches a function that takes it
    algorithmic = {f.name for f in dataclasses.fields(cls)} - set(settings.WORKFLOW_KEYS) - {"normals_k", "seed"}
    algorithmic -= {k for s, k in DIFFERENT_ON_PURPOSE if s == stage}
    assert algorithmic <= seen | ({"n_frames", "source_vertices", "target_factor", "cameras", "noise", "extra_targets"} if stage == "demo" else set())


def test_settings_are_frozen_and_validated():
    s = settings.for_stage("track", {"alpha": 2.0})
    assert s.alpha == 2.0 and s.max_iterations == settings.TrackSettings().max_iterations
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.alpha = 3.0
    with pytest.raises(ValueError, match=r"unknown setting\(s\) 'alhpa' for stage 'track'; known settings: .*alpha"):
        settings.for_stage("track", {"alhpa": 1})
    with pytest.raises(ValueError, match=r"setting track.alpha has bad value -1"):
        settings.for_stage("track", {"alpha": -1})
    with pytest.raises(ValueError, match=r"setting register.coarse_levels_skip has bad value 'sometimes'"):
        settings.for_stage("register", {"coarse_levels_skip": "sometimes"})
    assert settings.for_stage("hrbf", {"frames_per_job": "auto"}).kwargs() == {"normals_k": 12, "voxel": 0.004}
