"""One call for the whole pipeline: a capture (or a mesh animation) and a target in, the transplanted animation out.

:func:`run` writes a config file for one dataset into the output folder and
runs the workflow there (the checkout's ``Snakefile``, with the interpreter
this package runs under), showing a progress bar over the jobs and the
frames of the running ones, and returns the paths of the results
(:class:`RunResult`). ``transplant run SCANS TARGET -o DIR`` is its command
line::

    import transplant

    result = transplant.run("scans/{frame}.ply", "character.obj", "out")
    print(result.exports["character"], result.table1)

A failed job ends the run with :class:`RunError`, naming the job's log.
"""

from __future__ import annotations

import json
import os
import queue
import re
import subprocess
import sys
import threading
from dataclasses import dataclass, field
from pathlib import Path

from .._util.progress import parse_line

#: the checkout's workflow (the package is installed editable from it)
SNAKEFILE = Path(__file__).resolve().parents[3] / "Snakefile"

#: dataset keys :func:`run` takes as keyword options (``workflow/schemas/config.schema.yaml``)
DATASET_OPTIONS = ("template", "target_transform", "landmarks", "reference_frame", "crop", "unit", "up_axis", "frames", "stride")

#: scan and mesh suffixes a scans folder is searched for, most common first
FOLDER_SUFFIXES = (".ply", ".obj", ".pcd", ".e57", ".las", ".laz", ".xyz", ".txt", ".npy", ".csv", ".asc", ".glb", ".gltf", ".off", ".stl", ".png")


@dataclass(frozen=True)
class RunResult:
    """The results of :func:`run`.

    Attributes
    ----------
    out_dir : Path
        The folder the workflow ran in.
    config : Path
        The config file written there (rerun with ``snakemake --configfile``).
    exports : dict of str to Path
        Export folder of the source and of each target (OBJ + PC2/MDD, USD, glb).
    frames : dict of str to list of Path
        Each target's transplanted frames (PLY), in frame order.
    report : Path
        The report's picture page (HTML).
    table1 : Path
        Table 1 (markdown).
    """

    out_dir: Path
    config: Path
    exports: dict = field(default_factory=dict)
    frames: dict = field(default_factory=dict)
    report: Path | None = None
    table1: Path | None = None

    def lines(self) -> list[str]:
        """The result paths, one line each (what ``transplant run`` prints at the end)."""
        out = [f"exports {name}: {path}" for name, path in self.exports.items()]
        return out + [f"report: {self.report}", f"Table 1: {self.table1}", f"config: {self.config}"]


class RunError(RuntimeError):
    """The workflow failed; ``log`` is the failing job's log file (None when it failed before any job)."""

    def __init__(self, message: str, log: Path | None = None):
        super().__init__(message)
        self.log = log


def scans_pattern(scans: str | os.PathLike) -> str:
    """The ``{frame}`` pattern of ``scans``: the pattern itself, or for a folder the pattern of the files in it.

    A folder's files of its most common scan suffix give the pattern: their
    common name prefix (without trailing digits), ``{frame}``, the suffix.

    Raises
    ------
    ValueError
        ``scans`` is neither a pattern with ``{frame}`` nor a folder holding
        scan files.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> d = pathlib.Path(tempfile.mkdtemp())
    >>> for f in ("scan_08.ply", "scan_09.ply", "scan_10.ply"): _ = (d / f).write_text("x")
    >>> scans_pattern(d) == str(d / "scan_{frame}.ply")
    True
    """
    text = str(scans)
    if "{frame}" in text:
        return text
    folder = Path(text)
    if not folder.is_dir():
        raise ValueError(
            f"scans {text!r} is neither a path pattern with {{frame}} (e.g. 'scans/scan_{{frame}}.ply') nor a folder; give one of them"
        )
    files = [p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in FOLDER_SUFFIXES]
    if not files:
        raise ValueError(f"scans folder {folder} holds no scan or mesh files ({', '.join(FOLDER_SUFFIXES)}); give a folder of frames")
    suffix = max(FOLDER_SUFFIXES, key=lambda s: sum(p.suffix.lower() == s for p in files))
    stems = sorted(p.stem for p in files if p.suffix.lower() == suffix)
    prefix = os.path.commonprefix(stems) if len(stems) > 1 else re.sub(r"\d+$", "", stems[0])
    prefix = re.sub(r"\d+$", "", prefix)
    real = next(p.suffix for p in files if p.suffix.lower() == suffix)
    return str(folder / f"{prefix}{{frame}}{real}")


def _load(path: str | os.PathLike, what: str):
    """A JSON or YAML file's value (``target_transform``, ``landmarks``, a config), the error naming the file."""
    from .configfile import load_text

    try:
        text = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ValueError(f"{what} file {path} does not exist; fix the path") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"{what} file {path} cannot be read ({exc}); check it") from None
    return load_text(text, str(path))


def write_config(
    scans: str | os.PathLike,
    target: str | os.PathLike,
    out_dir: str | os.PathLike,
    *,
    animation: bool = False,
    cameras: str | os.PathLike | None = None,
    name: str = "capture",
    config: dict | str | os.PathLike | None = None,
    **dataset,
) -> Path:
    """Write the config of one dataset into ``out_dir/config.yaml`` (absolute paths) and return its path.

    Parameters
    ----------
    scans : str or path-like
        A ``{frame}`` pattern or a folder of frames (:func:`scans_pattern`);
        with ``cameras``, the depth images' pattern (``{camera}`` and ``{frame}``).
    target : path-like
        The mesh that receives the animation.
    out_dir : path-like
    animation : bool
        ``scans`` are a mesh animation (same connectivity each frame), not scans.
    cameras : path-like, optional
        The cameras JSON of a depth capture.
    name : str
        The dataset's name (its results go to ``out_dir/results/{name}/``).
    config : dict or path-like, optional
        More settings (a mapping or a YAML/JSON file): its sections override
        the defaults key by key; its ``datasets: {name: {...}}`` entry adds keys
        to the dataset.
    **dataset
        Dataset keys of :data:`DATASET_OPTIONS`. ``target_transform`` and
        ``landmarks`` may be given as files (YAML or JSON).

    Raises
    ------
    ValueError
        An unknown option, a missing target, a bad ``scans``, or an unreadable file.
    """
    unknown = sorted(set(dataset) - set(DATASET_OPTIONS))
    if unknown:
        raise ValueError(f"unknown option(s) {', '.join(unknown)}; known options: animation, cameras, name, config, "
                         f"cores, progress, {', '.join(DATASET_OPTIONS)}")
    target = Path(target)
    if not target.is_file():
        raise ValueError(f"target {target} does not exist or is not a file; give the mesh that receives the animation")
    if animation and cameras is not None:
        raise ValueError("--animation and --cameras exclude each other: an animation is meshes, a depth capture images")
    pattern = str(scans) if cameras is not None else scans_pattern(scans)
    pattern = os.path.abspath(pattern)
    entry: dict = {"target": str(target.resolve())}
    if cameras is not None:
        entry["depth"] = {"images": pattern, "cameras": str(Path(cameras).resolve())}
    else:
        entry["animation" if animation else "scans"] = pattern
    for key, value in dataset.items():
        if value is None:
            continue
        if key in ("target_transform", "landmarks") and isinstance(value, (str, os.PathLike)):
            value = _load(value, key)
        if key == "template":
            value = str(Path(value).resolve())
        entry[key] = value
    extra = (_load(config, "config") or {}) if isinstance(config, (str, os.PathLike)) else dict(config or {})
    if not isinstance(extra, dict):
        raise ValueError(f"config {config}: expected a mapping of sections (track:, export:, ...)")
    given = (extra.pop("datasets", None) or {})
    if set(given) - {name}:
        raise ValueError(f"config {config}: its datasets: may hold only the dataset {name!r} (keys added to it); "
                         f"it holds {', '.join(map(str, given))}")
    entry.update(given.get(name) or {})
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "config.yaml"
    path.write_text(json.dumps({"datasets": {name: entry}, **extra}, indent=2) + "\n")  # JSON is YAML
    return path


def _command(config: Path, out_dir: Path, cores: int, targets: list[str]) -> list[str]:
    if not SNAKEFILE.is_file():
        raise RunError(f"the workflow {SNAKEFILE} is not there; transplant.run needs the package installed from its checkout (pip install -e)")
    return [sys.executable, "-m", "snakemake", "-s", str(SNAKEFILE), "--directory", str(out_dir), "--configfile", str(config),
            "--cores", str(int(cores)), *targets]


class _Monitor:
    """Reads Snakemake's output: jobs done of all, the running jobs' stages and their logs, a failing job's log."""

    STEPS = re.compile(r"(\d+) of (\d+) steps \(")
    RULE = re.compile(r"^(?:local)?rule (\w+):$")
    FIELD = re.compile(r"^\s+(jobid|log|wildcards): (.*)$")
    DONE = re.compile(r"^Finished jobid: (\d+)")
    ERROR = re.compile(r"^Error in rule (\w+):$")

    def __init__(self, out_dir: Path):
        self.out_dir = out_dir
        self.done = self.total = 0
        self.running: dict[str, dict] = {}  # jobid -> {rule, log, wildcards}
        self.block: dict | None = None
        self.failed: dict | None = None
        self.tail: list[str] = []

    def feed(self, line: str) -> None:
        line = line.rstrip("\n")
        self.tail = (self.tail + [line])[-60:]
        if m := self.STEPS.search(line):
            self.done, self.total = int(m.group(1)), int(m.group(2))
        elif m := self.ERROR.match(line):
            self.block = self.failed = {"rule": m.group(1)}
        elif m := self.RULE.match(line.strip()):
            self.block = {"rule": m.group(1)}
        elif (m := self.FIELD.match(line)) and self.block is not None:
            key, value = m.group(1), m.group(2)
            self.block[key] = value.split(" (check log")[0].split(", ")[0] if key == "log" else value
            if key == "jobid" and self.block is not self.failed:
                self.running[value] = self.block
        elif m := self.DONE.match(line):
            self.running.pop(m.group(1), None)

    def status(self) -> str:
        """One line: a bar over the jobs, then each running job's stage and its last frame line."""
        width = 24
        filled = int(width * self.done / self.total) if self.total else 0
        parts = []
        for job in list(self.running.values())[:3]:
            step = self._last_step(job.get("log"))
            chunk = re.search(r"chunk=([^,]+)", job.get("wildcards", ""))
            parts.append(step or f"{job['rule']}{' ' + chunk.group(1) if chunk else ''}")
        return f"[{'#' * filled}{'.' * (width - filled)}] {self.done}/{self.total or '?'} jobs" + (" | " + "; ".join(parts) if parts else "")

    def _last_step(self, log: str | None) -> str | None:
        """The last progress line of a job's log (:func:`transplant._util.progress.parse_line`), shortened."""
        if not log:
            return None
        try:
            with open(self.out_dir / log, "rb") as fh:
                fh.seek(0, 2)
                fh.seek(max(0, fh.tell() - 4096))
                lines = fh.read().decode("utf-8", "replace").splitlines()
        except OSError:
            return None
        for text in reversed(lines):
            step = parse_line(text)
            if step is not None:
                label, s = step
                return f"{label} {s.frame} ({s.index}/{s.total}, ETA {s.eta:.0f} s)"
        return None


def run(scans, target, out_dir="transplant-out", *, cores: int = 2, progress=None, **options) -> RunResult:
    """Run the whole pipeline on a capture (or a mesh animation) and a target; return the result paths.

    Parameters
    ----------
    scans : str or path-like
        A ``{frame}`` pattern or a folder of frames (see :func:`write_config`).
    target : path-like
        The mesh that receives the animation.
    out_dir : path-like
        Where the config, results, logs and benchmarks are written.
    cores : int
        Cores Snakemake may use.
    progress : file-like, False or None
        Where the progress goes: None for standard error, False for none.
        On a terminal it is one bar redrawn in place, otherwise one line per
        change of the jobs done.
    **options
        Options of :func:`write_config` (``animation``, ``cameras``, ``name``,
        ``config``, and the dataset keys of :data:`DATASET_OPTIONS`).

    Returns
    -------
    RunResult

    Raises
    ------
    ValueError
        A bad option or input (before anything runs).
    RunError
        The workflow failed; its ``log`` names the failing job's log.
    """
    out = Path(out_dir).resolve()
    config = write_config(scans, target, out, **options)
    name = next(iter(json.loads(config.read_text())["datasets"]))
    stream = sys.stderr if progress is None else progress
    proc = subprocess.Popen(_command(config, out, cores, []), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            bufsize=1, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    lines: queue.Queue = queue.Queue()
    def read() -> None:
        for text in proc.stdout:
            lines.put(text)

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    monitor, shown, tty = _Monitor(out), None, bool(stream) and hasattr(stream, "isatty") and stream.isatty()
    while True:
        try:
            monitor.feed(lines.get(timeout=0.5))
        except queue.Empty:
            if proc.poll() is not None and not reader.is_alive():
                break
        if stream:
            line = monitor.status()
            if tty:
                stream.write("\r" + line[:160].ljust(160))
                stream.flush()
            elif (monitor.done, monitor.total, len(monitor.running)) != shown:
                shown = (monitor.done, monitor.total, len(monitor.running))
                print(line, file=stream, flush=True)
    while not lines.empty():
        monitor.feed(lines.get())
    if stream and tty:
        stream.write("\n")
    if proc.wait() != 0:
        failed = monitor.failed
        if failed is not None:
            log = out / failed["log"] if failed.get("log") else None
            raise RunError(f"job {failed['rule']} failed; see its log {log}" if log else f"job {failed['rule']} failed", log)
        raise RunError("the workflow stopped before any job:\n" + "\n".join(x for x in monitor.tail if x.strip())[-3000:])
    return result_paths(out, config, name)


def result_paths(out_dir: Path, config: Path, name: str) -> RunResult:
    """The :class:`RunResult` of a finished run of dataset ``name`` in ``out_dir``."""
    results = out_dir / "results" / name
    exports = {p.name: p for p in sorted((results / "export").iterdir()) if p.is_dir()} if (results / "export").is_dir() else {}
    from ..io.meshio import natural_key

    frames = {}
    for target in (t for t in exports if t != "source"):
        files = (results / target / "transplant").glob("*/*.ply")
        frames[target] = sorted(files, key=lambda p: natural_key(p.stem))
    return RunResult(out_dir, config, exports, frames, results / "report" / "index.html", results / "report" / "table1.md")
