import os

import numpy as np
import pandas as pd
import pytest

from transplant import report

HEADER = "s\th:m:s\tmax_rss\tmax_vms\tmax_uss\tmax_pss\tio_in\tio_out\tmean_load\tcpu_time\n"


def _bench(root, stage, job, seconds, end):
    d = root / stage
    d.mkdir(parents=True, exist_ok=True)
    p = d / f"{job}.tsv"
    p.write_text(HEADER + f"{seconds}\t0:00:01\t100\t200\t50\t60\t0\t0\t50\t{seconds}\n")
    os.utime(p, (end, end))


def _metrics(results, stage, name, rows):
    d = results / "metrics" / stage
    d.mkdir(parents=True, exist_ok=True)
    pd.DataFrame(rows).to_csv(d / f"{name}.csv", index=False)


def test_partial_pipeline_reads_not_built(tmp_path):
    results, bench = tmp_path / "results", tmp_path / "bench"
    (results / "track").mkdir(parents=True)
    for f in ("000", "001", "002"):
        (results / "track" / f"{f}.ply").write_text("x")
    _bench(bench, "hrbf", "000-001", 2.0, 1000.0)
    _bench(bench, "hrbf", "002", 1.5, 1001.0)
    _metrics(results, "hrbf", "000-001", [{"frame": "000", "n_points": 40000, "seconds": 1.0}, {"frame": "001", "n_points": 30000, "seconds": 1.0}])
    _metrics(results, "hrbf", "002", [{"frame": "002", "n_points": 30000, "seconds": 1.5}])
    values, secs = report.dataset_column(results, bench, kind="scans", n_vert_source=None, n_vert_target=None)
    assert values["# frames"] == "3"
    assert values["input pts"].startswith("100.0K")
    assert secs["t_hrbf"] == pytest.approx(3.5)
    for row in ("t_anirec", "t_reg", "t_retarget", "t_transplant", "# vert_source", "# vert_target"):
        assert values[row] == report.NOT_BUILT
    assert np.isnan(secs["t_reg"])
    # wall time: first job started at 1000 - 2, last ended at 1001
    assert secs["workflow wall time"] == pytest.approx(3.0)


def test_full_table_sums_stages(tmp_path):
    results, bench = tmp_path / "results", tmp_path / "bench"
    stages = {"demo": 1, "hrbf": 4, "template": 2, "track": 8, "hrbf_target": 1, "register": 5, "retarget": 0.5, "bind": 0.25, "transplant": 3}
    for i, (st, s) in enumerate(stages.items()):
        _bench(bench, st, "job", s, 2000.0 + 10 * i)
    values, secs = report.dataset_column(results, bench, kind="demo", n_vert_source=3000, n_vert_target=15000)
    assert secs["t_anirec"] == pytest.approx(14)
    assert secs["t_reg"] == pytest.approx(6)
    assert secs["t_transplant"] == pytest.approx(3.25)
    assert values["# vert_target"] == "15.0K (15000)"
    display, numeric = report.table1({"demo": (values, secs)})
    assert list(display.index[:8]) == report.PAPER_ROWS
    md = report.to_markdown(display)
    assert "| t_anirec | 14.00 s |" in md
    assert report.NOT_BUILT not in display["demo"].iloc[2:].tolist()


def test_animation_dataset_has_no_anirec(tmp_path):
    results, bench = tmp_path / "results", tmp_path / "bench"
    _bench(bench, "animation", "0-9", 0.3, 10.0)
    values, _ = report.dataset_column(results, bench, kind="animation", n_vert_source=10, n_vert_target=30)
    assert values["t_anirec"] == report.ANIMATION_GIVEN
    assert values["input pts"] == "n/a"


def test_corrupt_benchmark_named(tmp_path):
    d = tmp_path / "bench" / "track"
    d.mkdir(parents=True)
    (d / "x.tsv").write_text("foo\tbar\n1\t2\n")
    with pytest.raises(ValueError, match="x.tsv"):
        report.read_benchmarks(tmp_path / "bench")


def test_frame_timings_merge_stages(tmp_path):
    _metrics(tmp_path, "hrbf", "a", [{"frame": "010", "seconds": 1.0}, {"frame": "002", "seconds": 2.0}])
    _metrics(tmp_path, "track", "a", [{"frame": "002", "seconds": 0.2}, {"frame": "010", "seconds": 0.1}])
    ft = report.frame_timings(tmp_path)
    assert ft["frame"].tolist() == ["002", "010"]
    assert ft["t_track"].tolist() == [0.2, 0.1]
