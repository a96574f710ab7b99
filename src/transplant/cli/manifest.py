"""Content stamps of the user's input files: a changed file is seen by its content, not its time stamp.

Snakemake reruns a job when an input is newer than its outputs. A scan
restored from a backup (``cp -p``, ``rsync -a``, ``tar x``) keeps its old
time stamp, so a file with new content would never rerun; a ``touch`` of an
unchanged file would rerun everything after it. The workflow therefore
gives every user input file (scan, animation frame, target, template) a
*stamp*: a small file ``results/{dataset}/.inputs/{kind}/{name}.sha256``
holding the SHA-256 of the content and the size, time stamp and inode it was
computed for. The rules depend on the stamps (and on the files themselves
only as ``ancient``: they must exist, their time stamps do not count).

:func:`refresh` runs when the workflow starts. It hashes a file only when
its size, time stamp or inode differ from its stamp's, so a start-up over
thousands of unchanged frames costs a ``stat`` each. A stamp's own time
stamp moves only when the content hash changes; a new stamp takes the
input's time stamp, so results computed before the stamp existed stay
current.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

#: Folder of the stamps below ``results/{dataset}/`` (hidden: no target name can start with a dot).
STAMP_DIR = ".inputs"

_BLOCK = 1 << 20


def stamp_path(results: str, dataset: str, kind: str, name: str) -> str:
    """Where the stamp of input ``name`` of ``kind`` (``frames``, ``targets``, ``template``) of ``dataset`` is."""
    return "/".join([results, dataset, STAMP_DIR, kind, f"{name}.sha256"])


def sha256(path: str | os.PathLike) -> str:
    """Hex SHA-256 of a file's content, read in blocks."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(_BLOCK), b""):
            h.update(block)
    return h.hexdigest()


def _key(st: os.stat_result) -> dict:
    return {"size": st.st_size, "mtime_ns": st.st_mtime_ns, "inode": st.st_ino, "device": st.st_dev}


def _read(stamp: Path) -> dict | None:
    try:
        record = json.loads(stamp.read_text())
    except (OSError, ValueError):
        return None
    return record if isinstance(record, dict) and isinstance(record.get("sha256"), str) else None


def refresh(path: str | os.PathLike, stamp: str | os.PathLike) -> bool:
    """Bring the stamp of input ``path`` up to date; True when its content changed (the stamp is then new).

    Parameters
    ----------
    path : path-like
        The user's input file.
    stamp : path-like
        Its stamp (:func:`stamp_path`).

    Returns
    -------
    bool
        True when the stamp was written with a new hash: the stamp is then
        newer than every result, and the jobs that read ``path`` rerun. A
        first stamp takes ``path``'s own time stamp and returns False.

    Raises
    ------
    ValueError
        When ``path`` cannot be read (naming it and the fix) or the stamp
        cannot be written (naming it).
    """
    from ..io.inputs import unreadable
    from ..io.meshio import atomic_path

    stamp = Path(stamp)
    try:
        st = os.stat(path)
    except OSError as exc:
        raise unreadable(path, exc, "input file") from None
    old = _read(stamp)
    key = _key(st)
    if old is not None and all(old.get(k) == v for k, v in key.items()):
        return False
    try:
        digest = sha256(path)
    except OSError as exc:
        raise unreadable(path, exc, "input file") from None
    record = json.dumps({"sha256": digest, **key, "file": str(path)}) + "\n"
    if old is None:
        times = (st.st_atime_ns, st.st_mtime_ns)  # a first stamp: as old as the file
    elif old["sha256"] == digest:
        s = stamp.stat()
        times = (s.st_atime_ns, s.st_mtime_ns)  # same content: the stamp keeps its time
    else:
        times = None  # new content: the stamp is newer than every result
    try:
        with atomic_path(stamp) as tmp:
            Path(tmp).write_text(record)
        if times is not None:
            os.utime(stamp, ns=times, follow_symlinks=False)
    except OSError as exc:
        raise ValueError(
            f"cannot write the input stamp {stamp} ({exc.strerror or exc}); check that the results folder is writable"
        ) from None
    return times is None
