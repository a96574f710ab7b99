"""Content stamps of the user's input files (transplant.cli.manifest)."""

import os
import time

from transplant.cli import manifest


def test_a_stamp_moves_only_when_the_content_changes(tmp_path):
    scan, stamp = tmp_path / "s.ply", tmp_path / "results" / "d" / ".inputs" / "frames" / "1.sha256"
    scan.write_bytes(b"first")
    os.utime(scan, (1_000_000, 1_000_000))
    assert manifest.refresh(scan, stamp) is False
    assert stamp.stat().st_mtime == 1_000_000  # a first stamp is as old as its file: earlier results stay current
    # touched, same content: the stamp keeps its time
    os.utime(scan, None)
    assert manifest.refresh(scan, stamp) is False and stamp.stat().st_mtime == 1_000_000
    # replaced by other content with an older time stamp (cp -p, rsync -a, tar x): the stamp is new
    other = tmp_path / "backup.ply"
    other.write_bytes(b"other")
    os.utime(other, (500_000, 500_000))
    os.replace(other, scan)
    before = time.time()
    assert manifest.refresh(scan, stamp) is True
    assert stamp.stat().st_mtime >= before - 1
    # unchanged since: nothing is hashed again (size, time stamp and inode match)
    calls = []
    real = manifest.sha256
    manifest.sha256 = lambda p: calls.append(p) or real(p)
    try:
        assert manifest.refresh(scan, stamp) is False
    finally:
        manifest.sha256 = real
    assert calls == []


def test_a_stamp_is_not_written_through_a_planted_link(tmp_path):
    scan, stamp = tmp_path / "s.ply", tmp_path / "st" / "1.sha256"
    scan.write_bytes(b"data")
    outside = tmp_path / "outside.txt"
    outside.write_text("keep")
    stamp.parent.mkdir()
    stamp.symlink_to(outside)
    manifest.refresh(scan, stamp)
    assert outside.read_text() == "keep" and not stamp.is_symlink()
