"""Memory and run time the workflow's jobs declare (``resources: mem_mb, runtime``), from the data size.

Every rule's estimate is here, one entry of :data:`COST` per stage: the
seconds and megabytes of one job as functions of a :class:`Size`, measured
on this project's benches (``bench/bench_resources.py`` for the per-target
stages at 144K and 576K target vertices, the demo and the 1000-frame bench
for the per-frame stages), reading and writing included. A job declares
:data:`SAFETY` times the measured seconds plus :data:`STARTUP_S`, and the
measured megabytes times :data:`MEMORY_SAFETY`; a job retried with
``--retries`` gets its attempt number times as much.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

#: Factor on the measured seconds (a loaded or slower node).
SAFETY = 3.0
#: Factor on the measured peak memory.
MEMORY_SAFETY = 1.5
#: Seconds of a job's start-up: the interpreter, imports, reading the inputs.
STARTUP_S = 10.0


@dataclass(frozen=True)
class Size:
    """What a job's cost depends on.

    Attributes
    ----------
    points : int
        Scan points of the largest frame of the job.
    source_vertices : int
        Vertices of the source (the template, or the animation's meshes).
    target_vertices : int
        Vertices of the job's target (the largest target for jobs of all targets).
    frames : int
        Frames of the job (1 for the stages that run once).
    targets : int
        Targets of the dataset.
    """

    points: int = 0
    source_vertices: int = 0
    target_vertices: int = 0
    frames: int = 1
    targets: int = 1


def _per_frame(a: float, b: float):
    return lambda s: s.frames * (a + b * s.target_vertices)


#: stage -> (seconds, MB) of one job as functions of a :class:`Size`.
#:
#: Measured (``/usr/bin/time -v``, 2 loaded cores; ``bench/out/resources.tsv``):
#: ``hrbf_target`` 8.6 s / 334 MB at 144K target vertices, 9.9 s / 381 MB at
#: 576K, 84.3 s / 1228 MB at 2.3M; ``register`` 8.9 s / 354 MB, 19.1 s /
#: 608 MB and 110.3 s / 1624 MB (3000 source vertices); ``transplant`` (2
#: frames) 11.1 s / 433 MB at 144K, and 259 s / 3.8 GB for a 2.3M-vertex
#: target's job. The per-frame stages: HRBF 1.25 s a frame at 16K points,
#: tracking 0.55 s at 2856 vertices, retargeting 16 ms at 3000 vertices
#: (3.5 s / 76 MB for 2 frames of 3000 vertices with the set-up); memory from
#: the jobs' ``max_rss`` (230-330 MB on the demo).
COST = {
    # reading, converting and writing a frame; a depth capture's pixels each get a 3 x 3 normal fit
    "capture": (lambda s: s.frames * (0.05 + 2e-6 * s.points), lambda s: 300 + 3e-4 * s.points),
    "hrbf": (lambda s: s.frames * 5e-5 * s.points, lambda s: 300 + 2e-3 * s.points),
    "template": (lambda s: 2e-4 * s.points + 2e-3 * s.source_vertices, lambda s: 400 + 5e-3 * s.points),
    "track": (lambda s: s.frames * (5e-5 * s.source_vertices + 1e-5 * s.points),
              lambda s: 400 + 2e-2 * s.source_vertices + 1e-3 * s.frames * s.points),
    "hrbf_target": (lambda s: 5 + 3.5e-5 * s.target_vertices, lambda s: 300 + 4.5e-4 * s.target_vertices),
    "register": (lambda s: 5 + 3e-4 * s.source_vertices + 4.8e-5 * s.target_vertices,
                 lambda s: 250 + 2e-2 * s.source_vertices + 6e-4 * s.target_vertices),
    "retarget": (lambda s: s.frames * (0.01 + 1e-6 * s.source_vertices), lambda s: 300 + 1e-2 * s.source_vertices),
    "bind": (lambda s: 2 + 2e-5 * s.target_vertices, lambda s: 300 + 1e-3 * s.target_vertices),
    # measured (bench/bench_scale.py): 144 s / 2.3 GB at 672K target vertices under a load of 13 on 2 cores
    "transfer_setup": (lambda s: 5 + 1.5e-4 * s.target_vertices, lambda s: 300 + 3e-3 * s.target_vertices),
    "transplant": (lambda s: 5 + s.frames * (0.02 + 5e-5 * s.target_vertices), lambda s: 300 + 1.7e-3 * s.target_vertices),
    # reading the frames dominates: about 20 us and 4 arrays of 12 bytes per vertex per frame
    "export": (lambda s: 2e-5 * s.frames * max(s.source_vertices, s.target_vertices),
               lambda s: 400 + 5e-5 * s.frames * max(s.source_vertices, s.target_vertices)),
    "evaluate": (lambda s: s.frames * (0.01 + 2e-6 * s.target_vertices), lambda s: 500 + 1e-4 * s.target_vertices),
    "demo": (lambda s: s.frames * (0.5 + 1e-4 * s.source_vertices), lambda s: 500 + 5e-4 * s.source_vertices),
    "report": (lambda s: 5 + 0.01 * s.frames, lambda s: 500 + 0.1 * s.frames),
    "report_figures": (lambda s: 30 * (1 + s.targets) + 1e-4 * s.target_vertices, lambda s: 800 + 5e-2 * s.target_vertices),
}


def runtime(stage: str, size: Size, attempt: int = 1) -> int:
    """``runtime`` in whole minutes (at least 1) of a job of ``stage``.

    Examples
    --------
    >>> runtime("transplant", Size(target_vertices=2_303_490, frames=4))
    24
    """
    seconds = STARTUP_S + SAFETY * COST[stage][0](size)
    return max(1, math.ceil(seconds * attempt / 60))


def mem_mb(stage: str, size: Size, attempt: int = 1) -> int:
    """``mem_mb`` of a job of ``stage``.

    Examples
    --------
    >>> mem_mb("register", Size(source_vertices=3000, target_vertices=2_303_490))
    2539
    >>> runtime("register", Size(source_vertices=3000, target_vertices=2_303_490))
    6
    """
    return int(math.ceil(MEMORY_SAFETY * COST[stage][1](size) * attempt))
