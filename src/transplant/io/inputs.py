"""Start-up checks of the user's input files: readable, in a supported format, of a usable size and shape.

The workflow runs these when it starts (:func:`transplant.cli.config.check_inputs`),
so a file that a job could not read stops the run before any job, with the
file and the fix named. Headers are read where they suffice (a PLY's
``element vertex`` line, an NPY's shape); an XYZ scan's first rows are parsed.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np

from .meshio import _HEADER_BYTES, MESH_SUFFIXES, POINT_SUFFIXES, _ply_header

#: Largest coordinate magnitude (and bounding-box diagonal) of a target: the
#: fits and solvers work with squared and cubed distances in double precision,
#: which lose every digit of a surface of size 1 placed beyond this.
MAX_COORDINATE = 1e12

#: Fewest triangles a target must have: fewer hold no volume for its HRBF.
MIN_TARGET_TRIANGLES = 4

#: Rows of an XYZ scan whose columns are checked when the workflow starts.
XYZ_ROWS_CHECKED = 100


def unreadable(path: str | os.PathLike, exc: OSError, what: str) -> ValueError:
    """The error for an input ``path`` that the system refused to open (``exc``), naming it and the fix."""
    if isinstance(exc, PermissionError):
        fix = "make it readable for the user running snakemake (e.g. chmod a+r, and a+x on its folders)"
    else:
        fix = "check the path and the disk"
    return ValueError(f"{what} {path} cannot be read ({exc.strerror or exc}); {fix}")


def check_folder(folder: str | os.PathLike, what: str) -> None:
    """Raise ``ValueError`` when ``folder`` exists but cannot be listed (no read or search permission)."""
    folder = Path(folder)
    if folder.is_dir() and not os.access(folder, os.R_OK | os.X_OK):
        raise ValueError(
            f"{what} folder {folder.resolve()} cannot be read (permission denied); make it readable for the user "
            "running snakemake (chmod a+rx)"
        )


def ply_element_count(path: str | os.PathLike, element: str = "vertex", what: str = "PLY file") -> int:
    """Count of ``element`` in a PLY file's header (the first :data:`transplant.io.meshio._HEADER_BYTES` bytes).

    ``comment`` and ``obj_info`` lines are skipped, so ``comment element vertex 7`` counts nothing.

    Raises
    ------
    ValueError
        Naming the file when it cannot be read, is not a PLY file, has no
        complete header in its first 64 KB, or has no such element.
    """
    try:
        with open(path, "rb") as fh:
            head = fh.read(_HEADER_BYTES)
    except OSError as exc:
        raise unreadable(path, exc, what) from None
    if not head.startswith(b"ply"):
        raise ValueError(f"{what} {path} is not a PLY file (it does not start with 'ply'); re-export it")
    header = _ply_header(head)
    if header is None:
        if head.find(b"end_header") < 0:
            raise ValueError(f"{what} {path}: its PLY header has no 'end_header' in its first {_HEADER_BYTES // 1024} KB; re-export it")
        raise ValueError(f"{what} {path}: its PLY header has a malformed 'element' or 'property' line; re-export it")
    for name, count, _ in header.elements:
        if name == element:
            return count
    raise ValueError(f"{what} {path}: its PLY header has no 'element {element}' line; re-export it")


def _xyz_rows(path: Path, what: str) -> int:
    """Data rows of an XYZ/TXT scan after checking the first :data:`XYZ_ROWS_CHECKED` hold 3 or 6 numbers."""
    rows = checked = 0
    try:
        with open(path, "rb") as fh:
            for number, line in enumerate(fh, 1):
                text = line.split(b"#")[0].strip()
                if not text:
                    continue
                rows += 1
                if checked < XYZ_ROWS_CHECKED:
                    checked += 1
                    _check_xyz_row(path, number, text, what)
    except OSError as exc:
        raise unreadable(path, exc, what) from None
    return rows


def _check_xyz_row(path: Path, number: int, text: bytes, what: str) -> None:
    if b"," in text or b";" in text:
        raise ValueError(
            f"{what} {path}, line {number}: the columns are separated by ',' or ';'; an XYZ scan has 3 or 6 "
            "whitespace-separated numbers a row: replace the separators by spaces (e.g. sed 's/[,;]/ /g')"
        )
    cols = text.split()
    try:
        [float(c) for c in cols]
    except ValueError:
        raise ValueError(
            f"{what} {path}, line {number}: {text[:80].decode('utf-8', 'replace')!r} is not a row of numbers; "
            "an XYZ scan holds only numbers (a header line must start with '#')"
        ) from None
    if len(cols) not in (3, 6):
        raise ValueError(
            f"{what} {path}, line {number} has {len(cols)} columns; an XYZ scan has 3 (x y z) or 6 (x y z nx ny nz): "
            "drop the other columns (e.g. awk '{print $1, $2, $3}')"
        )


def inspect_points(path: str | os.PathLike) -> int:
    """Number of points in a scan file, from its header where it has one.

    PLY (point cloud or mesh): the ``element vertex`` count; NPY: the
    array's first dimension; XYZ/TXT: the number of data rows (the file is
    read; its first rows must hold 3 or 6 whitespace-separated numbers);
    OBJ and OFF meshes: their vertices (:func:`inspect_mesh`); PCD, E57,
    LAS/LAZ: their headers' point counts, CloudCompare ASCII its data lines
    after checking its header names X, Y, Z (:func:`transplant.io.capture.count_points`);
    STL and glTF/glb are read.

    Raises
    ------
    ValueError
        Naming the file when it is missing, unreadable, empty, has an
        unreadable header, columns other than 3 or 6, or no points, or has an
        unsupported extension.
    """
    from .capture import CLOUD_SUFFIXES, MESH_SCAN_SUFFIXES, TEXT_SUFFIXES, ascii_columns, count_points, has_header

    path = Path(path)
    suffix = path.suffix.lower()
    known = POINT_SUFFIXES | MESH_SCAN_SUFFIXES | CLOUD_SUFFIXES
    if suffix not in known:
        raise ValueError(f"scan {path}: unsupported format {path.suffix!r}; use one of {sorted(known)}")
    if not path.is_file():
        raise ValueError(f"scan {path} does not exist or is not a file; check the 'scans:' pattern")
    if path.stat().st_size == 0:
        raise ValueError(f"scan {path} is empty (0 bytes); re-export it or remove the frame")
    try:
        with open(path, "rb"):
            pass
    except OSError as exc:
        raise unreadable(path, exc, "scan") from None
    if suffix == ".ply":
        n = ply_element_count(path, "vertex", "scan")
    elif suffix in MESH_SCAN_SUFFIXES:
        n = inspect_mesh(path, "scan")
    elif suffix == ".npy":
        try:
            arr = np.load(path, mmap_mode="r")
        except OSError as exc:
            if exc.errno is not None:
                raise unreadable(path, exc, "scan") from None
            raise ValueError(f"scan {path} is not a readable .npy file ({exc}); re-export it") from None
        except Exception as exc:  # noqa: BLE001 - any unreadable header
            raise ValueError(f"scan {path} is not a readable .npy file ({exc}); re-export it") from None
        if arr.ndim != 2 or arr.shape[1] not in (3, 6):
            raise ValueError(f"scan {path} holds an array of shape {arr.shape}; expected (n, 3) or (n, 6)")
        n = int(arr.shape[0])
    elif suffix in CLOUD_SUFFIXES or (suffix in TEXT_SUFFIXES and has_header(path)):
        if suffix in TEXT_SUFFIXES:
            ascii_columns(path)  # the header names X, Y, Z
        n = count_points(path)
    else:
        n = _xyz_rows(path, "scan")
    if n == 0:
        raise ValueError(f"scan {path} has 0 points; re-export it or remove the frame")
    return n


def inspect_depth_image(path: str | os.PathLike, cam) -> int:
    """Pixels of one depth image of camera ``cam`` (a :class:`transplant.io.capture.DepthCamera`), from its header.

    The most points the image can give (its valid pixels are counted only
    when a job reads it); :func:`transplant.io.capture.check_depth_image` checks it.

    Raises
    ------
    ValueError
        Naming the image and its camera when it is missing, unreadable, not
        a 16-bit single-channel image, or not of the camera's size.
    """
    from .capture import check_depth_image

    width, height = check_depth_image(path, cam)
    return int(width * height)


def inspect_mesh(path: str | os.PathLike, key: str) -> int:
    """Vertex count of a mesh file after checking its format (from the header for PLY and OFF).

    Raises
    ------
    ValueError
        Naming ``key`` and the file when the extension is not a supported
        mesh format, or the file is missing, unreadable or empty.
    """
    path = Path(path)
    if path.suffix.lower() not in MESH_SUFFIXES:
        raise ValueError(
            f"{key} {path}: unsupported mesh format {path.suffix!r}; use one of {sorted(MESH_SUFFIXES)} "
            "(convert it, e.g. with meshlab or trimesh)"
        )
    if not path.is_file():
        raise ValueError(f"{key} {path} does not exist or is not a file; fix the path in the config")
    if path.stat().st_size == 0:
        raise ValueError(f"{key} {path} is empty (0 bytes); re-export it")
    suffix = path.suffix.lower()
    if suffix == ".ply":
        return ply_element_count(path, "vertex", key)
    if suffix in (".stl", ".glb", ".gltf"):  # no vertex count in a header: read the mesh
        from .meshio import read_mesh

        try:
            return len(read_mesh(path).V)
        except OSError as exc:
            raise unreadable(path, exc, key) from None
    try:
        with open(path, "rb") as fh:
            if suffix == ".off":
                counts = _off_counts(fh)
                if counts is None:
                    raise ValueError(f"{key} {path}: unreadable OFF header; re-export it")
                return counts[0]
            return sum(1 for line in fh if _OBJ_VERTEX.match(line))
    except OSError as exc:
        raise unreadable(path, exc, key) from None


_OBJ_VERTEX = re.compile(rb"v[ \t]")
_OBJ_FACE = re.compile(rb"f[ \t]")


def _off_counts(fh) -> tuple[int, int] | None:
    """(vertices, faces) of an OFF file's header, or None when it is unreadable."""
    words: list[bytes] = []
    for line in fh:
        words += line.split(b"#")[0].split()
        if len(words) >= 4:
            break
    if words and words[0].upper().endswith(b"OFF"):
        words = words[1:]
    try:
        return int(words[0]), int(words[1])
    except (IndexError, ValueError):
        return None


def file_faces(path: str | os.PathLike) -> int | None:
    """Number of faces (of any number of sides) a mesh file declares, None where it cannot be told cheaply.

    PLY and OFF: from the header; OBJ: its ``f`` lines. Compared with the
    triangles a reader returns, it tells whether polygons were split.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    try:
        if suffix == ".ply":
            return ply_element_count(path, "face", "mesh")
        with open(path, "rb") as fh:
            if suffix == ".off":
                counts = _off_counts(fh)
                return None if counts is None else counts[1]
            if suffix == ".obj":
                return sum(1 for line in fh if _OBJ_FACE.match(line))
    except (OSError, ValueError):
        return None
    return None


def target_geometry_problem(V: np.ndarray, F: np.ndarray, path: str | os.PathLike) -> str | None:
    """Why the target mesh (``V``, ``F``) read from ``path`` cannot be used, or None.

    A target needs :data:`MIN_TARGET_TRIANGLES` triangles or more, must not
    be flat (its HRBF and its registration need a surface that encloses or at
    least bends through three dimensions) and must lie within
    :data:`MAX_COORDINATE` of the origin.
    """
    if len(F) < MIN_TARGET_TRIANGLES:
        return (
            f"target {path} has {len(F)} triangle(s); a target needs a surface of at least {MIN_TARGET_TRIANGLES} "
            "(the mesh that receives the animation): check that the right file is given"
        )
    extent = float(np.abs(V).max())
    lo, hi = V.min(axis=0), V.max(axis=0)
    diagonal = float(np.linalg.norm(hi - lo))
    if not extent < MAX_COORDINATE or not diagonal < MAX_COORDINATE:
        return (
            f"target {path} has coordinates of magnitude {extent:.3g} (bounding-box diagonal {diagonal:.3g}); the "
            f"workflow computes in double precision and needs them below {MAX_COORDINATE:.0e}: rescale the mesh "
            "(e.g. into metres) and move it near the origin, then give that scale and shift in target_transform"
        )
    centred = V - V.mean(axis=0)
    s = np.linalg.svd(centred, compute_uv=False)
    if s[0] == 0 or s[-1] <= 1e-9 * s[0]:
        return (
            f"target {path} is flat: all its vertices lie in one plane (or on one line), so it has no inside or "
            "outside for its signed distance; give a surface that bends through three dimensions (e.g. a closed "
            "mesh, or the sheet given a thickness)"
        )
    return None
