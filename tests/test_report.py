import os

import numpy as np
import pandas as pd
import pytest

from transplant.report import table as report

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
    _metrics(results, "track", "job", [{"frame": "000", "check_ok": True}])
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


def test_columns_per_target_share_the_reconstruction(tmp_path):
    """With several targets each column sums the reconstruction's jobs and its own; totals cover every job."""
    results, bench = tmp_path / "results", tmp_path / "bench"
    _bench(bench, "hrbf", "000", 4.0, 1000.0)
    _bench(bench, "template", "template", 2.0, 1002.0)
    _bench(bench, "track", "000", 8.0, 1010.0)
    for target, s, end in (("a", 1.0, 1020.0), ("b", 5.0, 1030.0)):
        for st in ("hrbf_target", "register", "retarget", "bind", "transplant"):
            _bench(bench / target, st, "job", s, end)
    shared = sorted(str(p) for p in (bench / st / f"{j}.tsv" for st, j in (("hrbf", "000"), ("template", "template"), ("track", "000"))))
    every = shared + [str(p) for p in sorted((bench / "a").rglob("*.tsv")) + sorted((bench / "b").rglob("*.tsv"))]
    cols = {}
    for target in ("a", "b"):
        files = shared + [str(p) for p in sorted((bench / target).rglob("*.tsv"))]
        cols[f"d/{target}"] = report.dataset_column(results, files, kind="scans", n_vert_source=10, n_vert_target=20,
                                                    metrics_files=[], n_frames=1, totals_from=every)
    (va, sa), (vb, sb) = cols["d/a"], cols["d/b"]
    assert sa["t_anirec"] == sb["t_anirec"] == pytest.approx(14.0)
    assert (sa["t_reg"], sb["t_reg"]) == (pytest.approx(2.0), pytest.approx(10.0))
    assert (sa["t_transplant"], sb["t_transplant"]) == (pytest.approx(2.0), pytest.approx(10.0))
    assert sa["total job time"] == sb["total job time"] == pytest.approx(14.0 + 5 * 1.0 + 5 * 5.0)
    display, _ = report.table1(cols)
    md = report.to_markdown(display, shared_note=True)
    assert "| data set | d/a | d/b |" in md and "One column per target" in md
    assert "One column per target" not in report.to_markdown(display)


def test_frames_failing_the_tracking_check_are_listed(tmp_path):
    results, bench = tmp_path / "results", tmp_path / "bench"
    _bench(bench, "track", "000-011", 2.0, 1000.0)
    _metrics(results, "track", "000-011", [{"frame": f"{i:03d}", "check_ok": i not in (3, 4) and i < 9, "seconds": 0.1} for i in range(12)])
    values, _ = report.dataset_column(results, bench, kind="scans", n_vert_source=None, n_vert_target=None, n_frames=12)
    assert values["frames failing the check"] == "5: 003, 004, 009, 010, 011"
    _metrics(results, "track", "000-011", [{"frame": "000", "check_ok": True}])
    values, _ = report.dataset_column(results, bench, kind="scans", n_vert_source=None, n_vert_target=None, n_frames=1)
    assert values["frames failing the check"] == "0"
    values, _ = report.dataset_column(tmp_path / "empty", bench, kind="scans", n_vert_source=None, n_vert_target=None)
    assert values["frames failing the check"] == report.NOT_BUILT
    values, _ = report.dataset_column(tmp_path / "empty", bench, kind="animation", n_vert_source=None, n_vert_target=None)
    assert values["frames failing the check"] == "n/a"
    display, _ = report.table1({"horse": report.dataset_column(results, bench, kind="scans", n_vert_source=None, n_vert_target=None)})
    assert "| frames failing the check | 0 |" in report.to_markdown(display)
