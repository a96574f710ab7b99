"""The per-stage target rules (workflow/rules/targets.smk): a dry run of `snakemake stage_<name>` on the
tiny dataset of test_workflow.py lists exactly that stage's jobs and the ones upstream of them."""

import pytest
from test_workflow import _job_counts, _snakemake, _tiny_dataset

#: stage -> its own rules; every stage also runs the stages before it that it reads
OWN = {
    "hrbf": {"hrbf", "hrbf_target"},
    "template": {"template"},
    "track": {"track"},
    "register": {"register"},
    "retarget": {"retarget"},
    "transplant": {"bind", "transfer_setup", "transplant"},
    "export": {"export"},
    "report": {"report", "report_figures"},
}
UPSTREAM = {
    "hrbf": set(),
    "template": set(),
    "track": {"hrbf", "template"},
    "register": {"hrbf", "template", "track", "hrbf_target"},
    "retarget": {"hrbf", "template", "track", "hrbf_target", "register"},
    "transplant": {"hrbf", "template", "track", "hrbf_target", "register", "retarget"},
    "export": {"hrbf", "template", "track", "hrbf_target", "register", "retarget", "bind", "transfer_setup", "transplant"},
    "report": {"hrbf", "template", "track", "hrbf_target", "register", "retarget", "bind", "transfer_setup", "transplant", "export"},
}


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """The tiny dataset (4 frames, chunks of 2 for hrbf and track), its rules and the full run's job counts."""
    work = tmp_path_factory.mktemp("stages")
    _tiny_dataset(work)
    rules = set(_snakemake(work, "--list-rules").stdout.split())
    full = _job_counts(_snakemake(work, "all", "--configfile", "my config.yaml", "-n", "--quiet", "rules").stdout)
    return work, rules, full


@pytest.mark.parametrize("stage", list(OWN))
def test_a_stage_target_runs_exactly_its_stage_and_what_it_reads(tiny, stage):
    work, rules, full = tiny
    proc = _snakemake(work, f"stage_{stage}", "--configfile", "my config.yaml", "-n", "--quiet", "rules")
    counts = _job_counts(proc.stdout)
    assert counts.pop(f"stage_{stage}") == 1 and counts.pop("total") == sum(counts.values()) + 1
    # (transfer_setup: where the workflow has that rule)
    own, upstream = OWN[stage] & rules, UPSTREAM[stage] & rules
    assert set(counts) == own | upstream
    # every dataset's jobs of the stage: as many as the whole run has
    assert {r: counts[r] for r in own} == {r: full[r] for r in own}
    if stage == "register":  # the registration reads only the reference frame's chunk of the reconstruction
        assert counts["track"] == counts["hrbf"] == 1 < full["track"]


def test_stage_targets_are_listed_beside_the_stage_rules(tiny):
    _, rules, _ = tiny
    assert {f"stage_{s}" for s in OWN} <= rules
    assert set(OWN) <= rules  # the stage's own rules keep their names (--forcerun track, set-resources)
