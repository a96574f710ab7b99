"""Resource estimates of the workflow's jobs (transplant.cli.resources) against measured costs."""

import pytest

from transplant.cli import resources
from transplant.cli.resources import Size, mem_mb, runtime


def test_every_stage_of_the_workflow_has_an_estimate(repo):
    import re

    rules = "".join(p.read_text() for p in (repo / "workflow" / "rules").glob("*.smk"))
    used = set(re.findall(r'(?:mem_mb|runtime)\("(\w+)"\)', rules))
    assert used == set(resources.COST), used ^ set(resources.COST)


def test_a_large_target_gets_what_its_jobs_were_measured_to_use():
    """A 2,303,490-vertex target: its transfer job took 259 s and 3.8 GB, its registration 0.9 GB."""
    big = Size(source_vertices=3000, target_vertices=2_303_490, frames=4)
    assert mem_mb("transplant", big) >= 3800 and runtime("transplant", big) * 60 >= 2 * 259
    # the registration neither asks for a node that does not exist nor for less than it uses
    assert 900 <= mem_mb("register", big) <= 8000
    assert runtime("register", big) >= 2
    # measured at 576K target vertices (bench/bench_resources.py): register 19.1 s, 608 MB; hrbf_target 9.9 s, 381 MB
    # measured at 2.3M: hrbf_target 84.3 s, 1228 MB; register 110.3 s, 1624 MB
    assert mem_mb("hrbf_target", big) >= 1228 and runtime("hrbf_target", big) * 60 >= 2 * 84.3
    assert mem_mb("register", big) >= 1624 and runtime("register", big) * 60 >= 2 * 110.3
    mid = Size(source_vertices=3000, target_vertices=575_874)
    assert mem_mb("register", mid) >= 608 and runtime("register", mid) * 60 >= 19.1
    assert mem_mb("hrbf_target", mid) >= 381 and runtime("hrbf_target", mid) * 60 >= 9.9


@pytest.mark.parametrize("stage", sorted(resources.COST))
def test_a_retried_job_gets_more(stage):
    s = Size(points=10_000, source_vertices=3000, target_vertices=9000, frames=10, targets=2)
    assert mem_mb(stage, s, attempt=2) > mem_mb(stage, s) > 0
    assert runtime(stage, s, attempt=3) >= runtime(stage, s) >= 1
