"""Progress lines for jobs that loop over frames.

A stage loop calls :meth:`Progress.step` once per finished frame, and the
job's log gets a line with the frame's name, its seconds, the elapsed time
and the estimated time left in the job (the mean seconds per finished frame
times the frames still to do)::

    from transplant._util.progress import Progress

    progress = Progress(len(frames), "track")
    for name in frames:
        ...                       # the frame's work
        progress.step(name)       # "track 012 (13/40): 0.08 s, elapsed 1.1 s, ETA 2.2 s"

or, wrapping the iterable, ``for name in progress_iter(frames, "track"): ...``.
The clock is ``time.perf_counter``; a step measures from the previous step
(or from the construction for the first).

Every frame gets its line when frames take ``min_interval`` (0.2 s) or more.
Faster frames (retargeting takes milliseconds) get a line at most every
``min_interval``, besides the first and the last frame, so that a job of
thousands of quick frames does not spend its time writing its log; each line
still counts every frame done.
"""

from __future__ import annotations

import logging
import re
import time
from typing import Callable, Iterable, Iterator, NamedTuple, TypeVar

T = TypeVar("T")

log = logging.getLogger("transplant")


class Step(NamedTuple):
    """One progress report.

    Attributes
    ----------
    frame : str
        Name of the finished frame.
    index : int
        How many frames are done, this one included (1-based).
    total : int
        Frames in the job.
    seconds : float
        Time of this frame.
    elapsed : float
        Time since the job's first frame started.
    eta : float
        Estimated seconds until the job's last frame is done.
    """

    frame: str
    index: int
    total: int
    seconds: float
    elapsed: float
    eta: float

    def line(self, label: str) -> str:
        """The log line.

        Examples
        --------
        >>> Step("012", 13, 40, 0.08, 1.1, 2.2).line("track")
        'track 012 (13/40): 0.08 s, elapsed 1.1 s, ETA 2.2 s'
        """
        return (
            f"{label} {self.frame} ({self.index}/{self.total}): {self.seconds:.2f} s, "
            f"elapsed {_duration(self.elapsed)}, ETA {_duration(self.eta)}"
        )


def _duration(seconds: float) -> str:
    """``'4.2 s'`` below a minute, ``'3 min 05 s'`` and ``'1 h 02 min'`` above."""
    if seconds < 60:
        return f"{seconds:.1f} s"
    if seconds < 3600:
        m, s = divmod(int(round(seconds)), 60)
        return f"{m} min {s:02d} s"
    h, m = divmod(int(round(seconds / 60)), 60)
    return f"{h} h {m:02d} min"


class Progress:
    """Per-frame progress of one job.

    Parameters
    ----------
    total : int
        Number of frames the job will process (> 0).
    label : str
        Prefix of every line, e.g. the stage name.
    logger : logging.Logger, optional
        Where the lines go (default: the ``transplant`` logger, INFO).
    clock : callable, optional
        Returns seconds; ``time.perf_counter`` by default (tests pass a
        fake clock).
    min_interval : float
        Least seconds between two lines; the first and the last frame are
        always logged.

    Raises
    ------
    ValueError
        If ``total`` is not a positive integer.
    """

    def __init__(
        self,
        total: int,
        label: str,
        logger: logging.Logger | None = None,
        clock: Callable[[], float] = time.perf_counter,
        min_interval: float = 0.2,
    ):
        if int(total) != total or total < 1:
            raise ValueError(f"progress total must be a positive number of frames, got {total!r}")
        if not min_interval >= 0:
            raise ValueError(f"progress min_interval must be a non-negative number of seconds, got {min_interval!r}")
        self.total = int(total)
        self.label = label
        self.logger = logger or log
        self.clock = clock
        self.min_interval = float(min_interval)
        self.done = 0
        self._start = self._last = clock()
        self._logged: float | None = None  # when the last line was written

    def step(self, frame) -> Step:
        """Record one finished frame, log its line (see ``min_interval``) and return it.

        Raises
        ------
        ValueError
            If more frames are reported than ``total``.
        """
        if self.done >= self.total:
            raise ValueError(f"{self.label}: frame {frame} reported after all {self.total} frames were done")
        now = self.clock()
        self.done += 1
        elapsed = now - self._start
        eta = elapsed / self.done * (self.total - self.done)
        s = Step(str(frame), self.done, self.total, now - self._last, elapsed, eta)
        self._last = now
        if self._logged is None or self.done == self.total or now - self._logged >= self.min_interval:
            self._logged = now
            self.logger.info(s.line(self.label))
        return s


def progress_iter(items: Iterable[T], label: str, total: int | None = None, logger: logging.Logger | None = None) -> Iterator[T]:
    """Yield ``items`` and log a progress line after each one's loop body.

    Parameters
    ----------
    items : iterable
        The frames (their ``str`` is the frame name in the line).
    label : str
        Prefix of every line.
    total : int, optional
        Number of items, when ``items`` has no ``len``.
    logger : logging.Logger, optional
    """
    items = list(items) if total is None else items
    if (len(items) if total is None else total) == 0:
        return
    p = Progress(len(items) if total is None else total, label, logger)
    for item in items:
        yield item
        p.step(item)


_LINE = re.compile(
    r"(?:^|: )(?P<label>[\w-]+) (?P<frame>\S+) \((?P<index>\d+)/(?P<total>\d+)\): (?P<seconds>[\d.]+) s, "
    r"elapsed (?P<elapsed>.+?), ETA (?P<eta>.+?)\s*$"
)
_UNITS = {"h": 3600.0, "min": 60.0, "s": 1.0}


def _seconds(text: str) -> float:
    """Seconds of a :func:`_duration` text (``'4.2 s'``, ``'3 min 05 s'``, ``'1 h 02 min'``)."""
    words = text.split()
    return sum(float(n) * _UNITS[u] for n, u in zip(words[::2], words[1::2]))


def parse_line(text: str) -> tuple[str, Step] | None:
    """The label and :class:`Step` of a progress line (:meth:`Step.line`, also inside a log line), or None.

    Examples
    --------
    >>> parse_line("2026-01-02 10:00:00,000 INFO transplant: track 012 (13/40): 0.08 s, elapsed 1.1 s, ETA 3 min 05 s")
    ('track', Step(frame='012', index=13, total=40, seconds=0.08, elapsed=1.1, eta=185.0))
    """
    m = _LINE.search(text)
    if m is None:
        return None
    try:
        elapsed, eta = _seconds(m.group("elapsed")), _seconds(m.group("eta"))
    except (KeyError, ValueError):
        return None
    return m.group("label"), Step(m.group("frame"), int(m.group("index")), int(m.group("total")), float(m.group("seconds")), elapsed, eta)
