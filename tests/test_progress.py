"""Per-frame progress lines (transplant._util.progress)."""

import logging

import pytest

from transplant._util.progress import Progress, progress_iter


class FakeClock:
    def __init__(self, times):
        self.times = list(times)

    def __call__(self):
        return self.times.pop(0)


def test_lines_give_frame_seconds_and_eta(caplog):
    # start at 10 s; frames take 2, 4 and 3 s
    clock = FakeClock([10.0, 12.0, 16.0, 19.0])
    p = Progress(4, "track", clock=clock)
    with caplog.at_level(logging.INFO, logger="transplant"):
        a, b, c = p.step("000"), p.step("001"), p.step("002")
    assert (a.seconds, b.seconds, c.seconds) == (2.0, 4.0, 3.0)
    assert (a.elapsed, c.elapsed) == (2.0, 9.0)
    # ETA = mean seconds per done frame x frames left: 2 x 3, 3 x 2, 3 x 1
    assert (a.eta, b.eta, c.eta) == (6.0, 6.0, 3.0)
    assert caplog.messages == [
        "track 000 (1/4): 2.00 s, elapsed 2.0 s, ETA 6.0 s",
        "track 001 (2/4): 4.00 s, elapsed 6.0 s, ETA 6.0 s",
        "track 002 (3/4): 3.00 s, elapsed 9.0 s, ETA 3.0 s",
    ]


def test_long_durations_are_minutes_and_hours():
    clock = FakeClock([0.0, 125.0, 7500.0])
    p = Progress(3, "hrbf", clock=clock)
    assert p.step("a").line("hrbf") == "hrbf a (1/3): 125.00 s, elapsed 2 min 05 s, ETA 4 min 10 s"
    assert p.step("b").line("hrbf") == "hrbf b (2/3): 7375.00 s, elapsed 2 h 05 min, ETA 1 h 02 min"


def test_progress_iter_logs_after_each_item(caplog):
    with caplog.at_level(logging.INFO, logger="transplant"):
        seen = []
        for name in progress_iter(["f1", "f2"], "export"):
            seen.append(name)
            assert len(caplog.messages) == len(seen) - 1  # the line comes after the loop body
    assert seen == ["f1", "f2"]
    assert [m.split(":")[0] for m in caplog.messages] == ["export f1 (1/2)", "export f2 (2/2)"]
    assert list(progress_iter([], "export")) == []


def test_errors():
    with pytest.raises(ValueError, match="positive number of frames"):
        Progress(0, "x")
    p = Progress(1, "x", clock=FakeClock([0.0, 1.0]))
    p.step("a")
    with pytest.raises(ValueError, match="frame b reported after all 1 frames"):
        p.step("b")


def test_docstring_examples_of_the_export_and_report_modules():
    import doctest

    from transplant.export import animation as export
    from transplant._util import progress
    from transplant.report import render

    for mod in (export, progress, render):
        failed, tried = doctest.testmod(mod)
        assert tried > 0 and failed == 0, mod.__name__


def test_quick_frames_get_a_line_at_most_every_min_interval(caplog):
    # frames of 0.5 s, a line at most every 2 s: the first frame, then whenever 2 s have passed, and the last
    clock = FakeClock([0.5 * i for i in range(11)])
    p = Progress(10, "retarget", clock=clock, min_interval=2.0)
    with caplog.at_level(logging.INFO, logger="transplant"):
        steps = [p.step(f"{i:03d}") for i in range(10)]
    assert [s.index for s in steps] == list(range(1, 11))  # every frame is still counted and returned
    assert [m.split(":")[0] for m in caplog.messages] == [
        "retarget 000 (1/10)", "retarget 004 (5/10)", "retarget 008 (9/10)", "retarget 009 (10/10)",
    ]
    # frames slower than the (default) interval each get their line
    p = Progress(3, "track", clock=FakeClock([0.0, 0.25, 0.5, 0.75]))
    caplog.clear()
    with caplog.at_level(logging.INFO, logger="transplant"):
        for name in "abc":
            p.step(name)
    assert len(caplog.messages) == 3
    with pytest.raises(ValueError, match="min_interval must be a non-negative number of seconds, got -1"):
        Progress(3, "x", min_interval=-1)
