"""Reading and writing meshes and point clouds; natural frame ordering.

Meshes: PLY (ascii or binary), OBJ, OFF, STL, glTF and glb. Point clouds: PLY
(with or without per-vertex normals ``nx, ny, nz``), XYZ text (3 or 6
columns), NPY ((n, 3) or (n, 6)). Every writer is atomic: it writes a
temporary file beside the target and renames it, so an interrupted job never
leaves a truncated artifact.

The package's own meshes (binary PLY with double-precision coordinates and
triangles, :func:`ply_bytes`) are read by a numpy reader
(:func:`read_ply_mesh`), OBJ files by :func:`transplant.io.asset.read_obj` (its
``v`` lines in order, polygons split into fans); every other mesh file goes
through trimesh, which is imported only then. An STL file, a triangle soup,
gives one vertex per distinct position in the order of first use (as STL
importers build it).
"""

from __future__ import annotations

import contextlib
import errno
import logging
import os
import re
import tempfile
from pathlib import Path
from typing import NamedTuple

import numpy as np

log = logging.getLogger(__name__)

MESH_SUFFIXES = {".ply", ".obj", ".off", ".stl", ".glb", ".gltf"}
POINT_SUFFIXES = {".ply", ".xyz", ".txt", ".npy"}


class Mesh(NamedTuple):
    """A triangle mesh.

    Attributes
    ----------
    V : (n, 3) float64
        Vertex positions.
    F : (m, 3) int64
        Triangle vertex indices.
    """

    V: np.ndarray
    F: np.ndarray


class PointSet(NamedTuple):
    """A point cloud, optionally with normals.

    Attributes
    ----------
    points : (n, 3) float64
    normals : (n, 3) float64 or None
    """

    points: np.ndarray
    normals: np.ndarray | None


def natural_key(text: str) -> list:
    """Sort key that orders embedded integers numerically (``2`` before ``10``).

    Examples
    --------
    >>> sorted(["f10", "f2", "f1"], key=natural_key)
    ['f1', 'f2', 'f10']
    """
    return [int(tok) if tok.isdigit() else tok for tok in re.split(r"(\d+)", str(text))]


def _umask() -> int:
    """The process's umask (read by setting it and restoring it at once)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


class OutputError(OSError):
    """An output could not be written (disk full, quota, permission): the message names the output and the fix."""


#: errno values of a full disk or an exhausted quota
_NO_SPACE = {errno.ENOSPC, getattr(errno, "EDQUOT", errno.ENOSPC)}


def output_error(path: str | os.PathLike, exc: OSError) -> OutputError:
    """The :class:`OutputError` for writing ``path`` failing with ``exc``."""
    if exc.errno in _NO_SPACE:
        fix = "free space on that disk (df -h shows it) or run in a directory on another disk, then rerun"
        what = "no space left on the device" if exc.errno == errno.ENOSPC else "the disk quota is exhausted"
    elif isinstance(exc, PermissionError) or exc.errno == errno.EROFS:
        fix = "make its folder writable for the user running the workflow"
        what = "permission denied" if exc.errno != errno.EROFS else "the file system is read-only"
    else:
        fix = "check the disk and rerun"
        what = exc.strerror or str(exc)
    return OutputError(exc.errno, f"cannot write {path}: {what}; {fix}")


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, suffix: str | None = None):
    """Yield a temporary path beside ``path``; rename it onto ``path`` on success.

    The temporary file is new (created exclusively), and the rename replaces
    whatever ``path`` is, a symbolic link included, without following it: a
    link planted where an output goes is replaced by the output, and the
    file it points to is left alone.

    Parameters
    ----------
    path : path-like
        Final destination. Its parent directory is created.
    suffix : str, optional
        Suffix of the temporary file (defaults to that of ``path``, so that
        writers which dispatch on the extension keep working).

    Raises
    ------
    OutputError
        When the disk is full, the quota exhausted or the folder not
        writable, naming ``path`` and the fix (no partial file is left).
    """
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=suffix or path.suffix, dir=path.parent)
        os.close(fd)
    except OSError as exc:
        raise output_error(path, exc) from None
    try:
        yield tmp
        # mkstemp creates the file 0600; a result gets the mode of any new file
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except OSError as exc:
        if isinstance(exc, OutputError) or exc.errno not in _NO_SPACE | {errno.EROFS}:
            raise  # (e.g. an input the writer reads: its own message)
        raise output_error(path, exc) from None
    finally:
        if os.path.lexists(tmp):
            os.unlink(tmp)


def _check_file(path: Path, kind: str) -> None:
    if not path.exists():
        raise ValueError(f"{kind} file {path} does not exist; check the path or pattern in the config")
    if not path.is_file():
        raise ValueError(f"{kind} path {path} is not a file")
    if path.stat().st_size == 0:
        raise ValueError(f"{kind} file {path} is empty (0 bytes); re-export it")


def read_mesh(path: str | os.PathLike) -> Mesh:
    """Read a triangle mesh, keeping the file's vertex order.

    Parameters
    ----------
    path : path-like
        A ``.ply``, ``.obj``, ``.off``, ``.stl``, ``.glb`` or ``.gltf`` file.

    Returns
    -------
    Mesh
        ``V`` (n, 3) float64 and ``F`` (m, 3) int64. Quads and polygons are
        split into triangles (fans ``0, j, j + 1`` for OBJ). A glTF scene's
        meshes are concatenated, placed by the scene's transforms.

    Raises
    ------
    ValueError
        When the file is missing, unreadable, truncated, has no triangles,
        has face indices out of range, or has non-finite coordinates. The
        message names the file.

    Notes
    -----
    Binary PLY files in the layout :func:`ply_bytes` writes are read by
    :func:`read_ply_mesh` (numpy only); other files by trimesh.
    """
    path = Path(path)
    _check_file(path, "mesh")
    if path.suffix.lower() not in MESH_SUFFIXES:
        raise ValueError(f"mesh file {path}: unsupported format {path.suffix!r}; use one of {sorted(MESH_SUFFIXES)}")
    own = read_ply_mesh(path) if path.suffix.lower() == ".ply" else None
    if own is not None:
        V, F = own.V, own.F
    elif path.suffix.lower() == ".obj":
        from .asset import read_obj

        obj = read_obj(path)
        V, F = obj.V, obj.F
    else:
        try:
            tm = _load_mesh_file(path)
        except OSError:
            raise
        except Exception as exc:  # the loaders raise many exception types
            raise ValueError(f"mesh file {path} could not be read ({exc}); check that it is a valid {path.suffix} file") from exc
        V = np.asarray(getattr(tm, "vertices", np.zeros((0, 3))), dtype=np.float64)
        F = np.asarray(getattr(tm, "faces", np.zeros((0, 3))), dtype=np.int64)
    if len(V) == 0 or F.ndim != 2 or len(F) == 0:
        raise ValueError(f"mesh file {path} has no triangles; a triangle mesh is needed here")
    if not np.isfinite(V).all():
        bad = int((~np.isfinite(V).all(axis=1)).sum())
        raise ValueError(f"mesh file {path} has {bad} vertices with NaN or infinite coordinates; repair the mesh")
    return Mesh(V, F)


def load_trimesh(path: str | os.PathLike):
    """Load a mesh as a ``trimesh.Trimesh`` with vertex order and attributes kept.

    Used where the file's own attributes (UVs, colours) must survive a
    round trip, e.g. the transplanted target frames.
    """
    path = Path(path)
    read_mesh(path)  # validation with clear messages
    return _load_mesh_file(path)


def _load_mesh_file(path: Path):
    """trimesh's mesh of ``path`` with the vertices and triangles :func:`read_mesh` gives.

    An OBJ is built from :func:`transplant.io.asset.read_obj` (per-vertex UVs
    where every vertex has one UV, vertex colours); an STL's equal
    positions are one vertex, in the order of first use.
    """
    import trimesh

    suffix = path.suffix.lower()
    if suffix == ".obj":
        from .asset import read_obj

        obj = read_obj(path)
        visual = None
        if obj.uv is not None:
            uv = np.zeros((len(obj.V), 2))
            uv[obj.F.ravel()] = obj.uv.reshape(-1, 2)
            if np.array_equal(uv[obj.F], obj.uv):  # no UV seam: one UV per vertex
                visual = trimesh.visual.TextureVisuals(uv=uv)
        tm = trimesh.Trimesh(obj.V, obj.F, visual=visual, process=False, validate=False)
        if obj.colors is not None:
            tm.visual.vertex_colors = np.clip(np.round(obj.colors * 255), 0, 255).astype(np.uint8)
        return tm
    tm = trimesh.load(str(path), process=False, maintain_order=True, force="mesh")
    if suffix == ".stl" and len(getattr(tm, "vertices", ())):
        V = np.asarray(tm.vertices)
        _, first, inverse = np.unique(V, axis=0, return_index=True, return_inverse=True)
        order = np.argsort(first)  # distinct positions in the order of first use
        rank = np.empty_like(order)
        rank[order] = np.arange(len(order))
        tm = trimesh.Trimesh(V[first[order]], rank[inverse.ravel()][np.asarray(tm.faces)], process=False, validate=False)
    return tm


#: significant digits of coordinates in text formats (OBJ, OFF): enough for float64
TEXT_DIGITS = 17


def ply_bytes(
    V: np.ndarray,
    F: np.ndarray,
    *,
    colors: np.ndarray | None = None,
    uv: np.ndarray | None = None,
    vertex_attributes: dict | None = None,
) -> bytes:
    """A binary little-endian PLY file with double-precision vertex coordinates.

    Single precision keeps about 7 digits: a mesh 1e4 of its sizes from the
    origin (georeferenced or millimetre data) would lose 6e-4 of its size in
    every stored frame. Coordinates are therefore written as ``double``.

    Parameters
    ----------
    V : (n, 3) float
    F : (m, 3) int
    colors : (n, 3) or (n, 4) uint8, optional
        Vertex colours (``red, green, blue[, alpha]``).
    uv : (n, 2) float, optional
        Texture coordinates (``s, t``).
    vertex_attributes : dict of str -> (n,) array, optional
        Further scalar vertex properties, written with their own dtype.

    Returns
    -------
    bytes
    """
    V = np.asarray(V, dtype="<f8")
    F = np.asarray(F)
    n = len(V)
    fields = [("x", "<f8"), ("y", "<f8"), ("z", "<f8")]
    columns = [V[:, 0], V[:, 1], V[:, 2]]
    if colors is not None:
        C = np.asarray(colors, dtype=np.uint8)
        for name, col in zip(("red", "green", "blue", "alpha"), C.T):
            fields.append((name, "u1"))
            columns.append(col)
    if uv is not None:
        UV = np.asarray(uv, dtype="<f4")
        fields += [("s", "<f4"), ("t", "<f4")]
        columns += [UV[:, 0], UV[:, 1]]
    for name, values in (vertex_attributes or {}).items():
        values = np.asarray(values)
        if values.shape != (n,) or values.dtype.kind not in "biuf" or name in {f for f, _ in fields}:
            continue  # only scalar numeric properties have a PLY type
        dt = values.dtype.newbyteorder("<").str
        if dt.lstrip("<>|") not in _PLY_NAMES:  # booleans as uchar, e.g. 64-bit integers as double
            dt = "u1" if values.dtype.kind == "b" else "<f8"
        fields.append((name, dt))
        columns.append(values)
    vertex = np.empty(n, dtype=fields)
    for (name, _), col in zip(fields, columns):
        vertex[name] = col
    return _ply_file(vertex, F)


#: numpy scalar type of each PLY property type
_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}
#: PLY property type of each little-endian numpy scalar type that :func:`ply_bytes` writes
_PLY_NAMES = {"f8": "double", "f4": "float", "u1": "uchar", "i1": "char", "u2": "ushort", "i2": "short",
              "u4": "uint", "i4": "int"}


def _ply_file(vertex: np.ndarray, F: np.ndarray) -> bytes:
    """Binary little-endian PLY of a vertex record (scalar fields of :data:`_PLY_NAMES` types) and triangles."""
    header = ["ply", "format binary_little_endian 1.0", f"element vertex {len(vertex)}"]
    header += [f"property {_PLY_NAMES[vertex.dtype[name].str.lstrip('<>|')]} {name}" for name in vertex.dtype.names]
    faces = np.empty(len(F), dtype=_FACE_RECORD)
    faces["count"] = 3
    faces["index"] = F
    header += [f"element face {len(F)}", "property list uchar int vertex_indices", "end_header"]
    return ("\n".join(header) + "\n").encode("ascii") + vertex.astype(vertex.dtype.newbyteorder("<")).tobytes() + faces.tobytes()


#: a triangle of a binary PLY face list ``list uchar int vertex_indices``
_FACE_RECORD = np.dtype([("count", "u1"), ("index", "<i4", (3,))])


class PlyMesh(NamedTuple):
    """A triangle mesh read from a PLY file in the layout :func:`ply_bytes` writes, with every vertex property.

    Attributes
    ----------
    vertex : (n,) structured array
        The file's vertex record: ``x, y, z`` float64 and any further scalar
        properties (colours ``red, green, blue[, alpha]``, UVs ``s, t``, ...).
    F : (m, 3) int64
        Triangle vertex indices.
    """

    vertex: np.ndarray
    F: np.ndarray

    @property
    def V(self) -> np.ndarray:
        """(n, 3) float64 vertex positions."""
        V = np.empty((len(self.vertex), 3))
        for k, c in enumerate("xyz"):
            V[:, k] = self.vertex[c]
        return V

    def ply_bytes(self, V: np.ndarray) -> bytes:
        """The same file with the vertex positions ``V`` (n, 3); faces and every other property kept."""
        V = np.asarray(V, dtype=np.float64)
        if V.shape != (len(self.vertex), 3):
            raise ValueError(f"V has shape {V.shape} but the mesh has {len(self.vertex)} vertices; pass (n, 3) positions in its vertex order")
        vertex = self.vertex.copy()
        for k, c in enumerate("xyz"):
            vertex[c] = V[:, k]
        return _ply_file(vertex, self.F)


_HEADER_BYTES = 1 << 16  # a PLY header longer than this is left to the general loaders


class _PlyHeader(NamedTuple):
    format: str  # {'ascii', 'binary_little_endian', 'binary_big_endian'} or what the file says
    elements: list  # [(name, count, [property tokens after 'property', ...]), ...] in file order
    offset: int  # byte offset of the data after ``end_header``

    @property
    def order(self) -> str | None:
        """Byte order ``'<'`` or ``'>'`` of a binary file, None for any other format."""
        return {"binary_little_endian": "<", "binary_big_endian": ">"}.get(self.format)


def _ply_header(head: bytes) -> _PlyHeader | None:
    """The header of a PLY file from its first bytes, or None when they hold no complete, well-formed header."""
    end = head.find(b"end_header")
    if not head.startswith(b"ply") or end < 0:
        return None
    stop = head.find(b"\n", end)
    if stop < 0:
        return None
    fmt, elements = "", []
    for line in head[:stop].decode("ascii", errors="replace").splitlines():
        tok = line.split()
        if len(tok) >= 2 and tok[0] == "format":
            fmt = tok[1]
        elif tok[:1] == ["element"]:
            if len(tok) != 3 or not tok[2].isdigit():
                return None
            elements.append((tok[1], int(tok[2]), []))
        elif tok[:1] == ["property"]:
            if not elements:
                return None
            elements[-1][2].append(tok[1:])
    return _PlyHeader(fmt, elements, stop + 1)


def _scalar_record(properties: list, order: str) -> np.dtype | None:
    """The record type of an element whose properties are all scalars of known types, else None."""
    fields = []
    for tok in properties:
        if len(tok) != 2 or tok[0] not in _PLY_TYPES:
            return None
        fields.append((tok[1], order + _PLY_TYPES[tok[0]]))
    try:
        return np.dtype(fields)
    except (TypeError, ValueError):  # duplicate or empty names
        return None


def read_ply_mesh(path: str | os.PathLike) -> PlyMesh | None:
    """Read a mesh in the layout :func:`ply_bytes` writes, without trimesh; None for any other file.

    The layout: binary little-endian; a ``vertex`` element of scalar
    properties with ``x, y, z`` as ``double``; then a ``face`` element whose
    one property is a ``list uchar int`` (or ``uint``) of exactly three
    indices per face; nothing else. Other files (ASCII, single-precision
    coordinates, polygons, further elements) give None: read them with
    :func:`read_mesh`, which then uses trimesh.

    Parameters
    ----------
    path : path-like

    Returns
    -------
    PlyMesh or None

    Raises
    ------
    ValueError
        The file is shorter than its header announces (truncated), or a face
        index is outside the vertex table. The message names the file.
    """
    path = Path(path)
    with open(path, "rb") as fh:
        h = _ply_header(fh.read(_HEADER_BYTES))
        if h is None or h.order != "<" or [e[0] for e in h.elements] != ["vertex", "face"]:
            return None
        (_, n, vprops), (_, m, fprops) = h.elements
        vertex = _scalar_record(vprops, "<")
        if vertex is None or any(vertex.fields.get(c, (None,))[0] != np.dtype("<f8") for c in "xyz"):
            return None
        if len(fprops) != 1 or len(fprops[0]) != 4 or fprops[0][0] != "list" or fprops[0][3] not in ("vertex_indices", "vertex_index"):
            return None
        count, index = (_PLY_TYPES.get(t) for t in fprops[0][1:3])
        if count != "u1" or index not in ("i4", "u4"):
            return None
        face = np.dtype([("count", "u1"), ("index", "<" + index, (3,))])
        need = h.offset + n * vertex.itemsize + m * face.itemsize
        size = os.fstat(fh.fileno()).st_size
        if size < need:
            raise ValueError(
                f"mesh file {path} is truncated: its header announces {n} vertices and {m} triangles "
                f"({need} bytes) but the file has {size} bytes; re-export it"
            )
        if size > need:  # polygons or trailing data: the general loader's business
            return None
        fh.seek(h.offset)
        V = np.fromfile(fh, dtype=vertex, count=n)
        faces = np.fromfile(fh, dtype=face, count=m)
    if (faces["count"] != 3).any():
        return None
    F = faces["index"].astype(np.int64)
    if m and (F.min() < 0 or F.max() >= n):
        raise ValueError(
            f"mesh file {path} has face indices from {F.min()} to {F.max()} but {n} vertices; the file is damaged, re-export it"
        )
    return PlyMesh(V, F)


def write_mesh(path: str | os.PathLike, V: np.ndarray, F: np.ndarray) -> None:
    """Write a triangle mesh atomically (binary PLY, or OBJ/OFF by extension).

    Coordinates keep double precision: PLY stores ``double`` (:func:`ply_bytes`),
    OBJ and OFF :data:`TEXT_DIGITS` significant digits.

    Parameters
    ----------
    path : path-like
    V : (n, 3) float
    F : (m, 3) int
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".ply":
        data = ply_bytes(V, F)
        with atomic_path(path) as tmp:
            Path(tmp).write_bytes(data)
        return
    import trimesh

    tm = trimesh.Trimesh(np.asarray(V, dtype=np.float64), np.asarray(F, dtype=np.int64), process=False)
    with atomic_path(path) as tmp:
        tm.export(tmp, file_type=suffix.lstrip("."), digits=TEXT_DIGITS)


_CHUNK_ROWS = 1 << 20  # rows converted at once by the binary PLY reader


def _binary_ply_vertices(path: Path):
    """Memory map of the vertex table of a binary PLY, or None to use the general loader.

    Handles the layout range scanners write: a binary header whose first
    element is ``vertex`` with scalar properties only. The map holds the
    file's own record type, so reading a 5M-point scan costs one pass over
    the file and no per-element Python work.
    """
    with open(path, "rb") as fh:
        h = _ply_header(fh.read(_HEADER_BYTES))
    if h is None or h.order is None or not h.elements or h.elements[0][0] != "vertex":
        return None
    count, dtype = h.elements[0][1], _scalar_record(h.elements[0][2], h.order)
    if dtype is None or not all(c in dtype.names for c in ("x", "y", "z")):
        return None
    if path.stat().st_size < h.offset + count * dtype.itemsize:
        raise ValueError(
            f"point cloud {path} is truncated: its header announces {count} vertices "
            f"({count * dtype.itemsize} bytes) but the file is shorter; re-export it"
        )
    if count == 0:
        return np.zeros(0, dtype=dtype)
    return np.memmap(path, dtype=dtype, mode="r", offset=h.offset, shape=(count,))


def _columns(rec, names: tuple[str, ...]) -> np.ndarray:
    """(n, len(names)) float64 from a structured (memory-mapped) array, converted in chunks."""
    out = np.empty((len(rec), len(names)))
    for a in range(0, len(rec), _CHUNK_ROWS):
        block = rec[a : a + _CHUNK_ROWS]
        for k, c in enumerate(names):
            out[a : a + len(block), k] = block[c]
    return out


def _read_ply_points(path: Path) -> PointSet:
    rec = _binary_ply_vertices(path)
    if rec is not None:
        normals = _columns(rec, ("nx", "ny", "nz")) if all(c in rec.dtype.names for c in ("nx", "ny", "nz")) else None
        return PointSet(_columns(rec, ("x", "y", "z")), normals)
    import trimesh

    try:
        obj = trimesh.load(str(path), process=False, maintain_order=True)
    except Exception as exc:
        raise ValueError(f"point cloud {path} could not be read ({exc}); check that it is a valid PLY file") from exc
    P = np.asarray(getattr(obj, "vertices", np.zeros((0, 3))), dtype=np.float64)
    normals = None
    raw = getattr(obj, "metadata", {}).get("_ply_raw", {})
    vert = raw.get("vertex", {}).get("data") if isinstance(raw, dict) else None
    # binary PLY gives a structured array, ascii PLY a dict of columns
    names = vert.keys() if isinstance(vert, dict) else (getattr(getattr(vert, "dtype", None), "names", None) or ())
    if vert is not None:
        if all(c in names for c in ("nx", "ny", "nz")):
            normals = np.column_stack([np.asarray(vert[c], dtype=np.float64).ravel() for c in ("nx", "ny", "nz")])
    return PointSet(P, normals)


def read_points(path: str | os.PathLike) -> PointSet:
    """Read a point cloud (a range scan) with optional normals.

    Rows with a non-finite coordinate (scanners write NaN for invalid pixels)
    are dropped, with a warning on the ``transplant.io.meshio`` logger that gives
    the count and the file; normals of zero length are treated as missing
    for the whole file (also logged). Binary PLY vertex tables and ``.npy``
    arrays are memory-mapped and converted in chunks, so a scan of millions
    of points costs about two float64 copies of its coordinates.

    Parameters
    ----------
    path : path-like
        ``.ply`` (vertices; normals from ``nx, ny, nz``), ``.xyz``/``.txt``
        (3 or 6 whitespace-separated columns) or ``.npy`` ((n, 3) or (n, 6)).
        Meshes (a PLY with faces, OBJ, glb, ...), PCD, E57, LAS/LAZ and
        CloudCompare ASCII files are read by :mod:`transplant.io.capture`.

    Returns
    -------
    PointSet

    Raises
    ------
    ValueError
        Missing, truncated or unreadable file, unsupported format, no points,
        or no finite point. The message names the file and the fix.
    """
    from .capture import SUFFIXES as CAPTURE_SUFFIXES, is_capture_file, read_capture

    path = Path(path)
    _check_file(path, "point cloud")
    suffix = path.suffix.lower()
    if is_capture_file(path):  # meshes, PCD, E57, LAS/LAZ, CloudCompare ASCII
        ps = read_capture(path)
        P, N = ps.points, ps.normals
    elif suffix == ".ply":
        ps = _read_ply_points(path)
        P, N = ps.points, ps.normals
    elif suffix in (".xyz", ".txt", ".npy"):
        try:
            A = np.load(path, mmap_mode="r") if suffix == ".npy" else np.loadtxt(path, ndmin=2)
        except Exception as exc:
            raise ValueError(f"point cloud {path} could not be read ({exc}); expected 3 or 6 numeric columns") from exc
        if A.ndim != 2 or A.shape[1] not in (3, 6) or A.dtype.kind not in "fiu":
            raise ValueError(
                f"point cloud {path} has shape {A.shape} and type {A.dtype}; "
                "expected (n, 3) points or (n, 6) points and normals, as numbers"
            )
        A = _chunked_float64(A)
        P, N = A[:, :3], (A[:, 3:6] if A.shape[1] == 6 else None)
    else:
        raise ValueError(f"point cloud {path}: unsupported format {path.suffix!r}; use one of {sorted(POINT_SUFFIXES | CAPTURE_SUFFIXES)}")
    if len(P) == 0:
        raise ValueError(f"scan {path} has 0 points; remove the frame or fix the scanner export")
    ok = np.isfinite(P).all(axis=1)
    if N is not None:
        ok &= np.isfinite(N).all(axis=1)
    if not ok.any():
        raise ValueError(f"scan {path} has no finite point (all {len(P)} are NaN or infinite); remove the frame or fix the scanner export")
    if not ok.all():
        log.warning(
            "scan %s: dropped %d of %d points with NaN or infinite coordinates or normals",
            path, int(len(ok) - ok.sum()), len(ok),
        )
        P = P[ok]
        N = None if N is None else N[ok]
    P = np.ascontiguousarray(P)
    if N is not None:
        length = np.linalg.norm(N, axis=1)
        if (length < 1e-12).any():
            log.warning(
                "scan %s: %d normals have zero length; ignoring the file's normals (they will be re-estimated)",
                path, int((length < 1e-12).sum()),
            )
            N = None
        else:
            N = np.ascontiguousarray(N / length[:, None])
    return PointSet(P, N)


def _chunked_float64(A: np.ndarray) -> np.ndarray:
    """float64 copy of a (memory-mapped) 2-D array, converted ``_CHUNK_ROWS`` rows at a time."""
    out = np.empty(A.shape, dtype=np.float64)
    for a in range(0, len(A), _CHUNK_ROWS):
        out[a : a + _CHUNK_ROWS] = A[a : a + _CHUNK_ROWS]
    return out


def write_points(path: str | os.PathLike, points: np.ndarray, normals: np.ndarray | None = None) -> None:
    """Write a point cloud atomically: binary PLY, ``.xyz`` text or ``.npy``.

    Parameters
    ----------
    path : path-like
    points : (n, 3) float
    normals : (n, 3) float, optional
    """
    path = Path(path)
    P = np.asarray(points, dtype=np.float64)
    suffix = path.suffix.lower()
    with atomic_path(path) as tmp:
        if suffix == ".npy":
            A = P if normals is None else np.hstack([P, normals])
            with open(tmp, "wb") as fh:
                np.save(fh, A)
        elif suffix in (".xyz", ".txt"):
            A = P if normals is None else np.hstack([P, normals])
            np.savetxt(tmp, A, fmt="%.9g")
        elif suffix == ".ply":
            fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
            cols = [P[:, 0], P[:, 1], P[:, 2]]
            if normals is not None:
                fields += [("nx", "<f4"), ("ny", "<f4"), ("nz", "<f4")]
                cols += [normals[:, 0], normals[:, 1], normals[:, 2]]
            rec = np.empty(len(P), dtype=fields)
            for (name, _), col in zip(fields, cols):
                rec[name] = col
            header = "ply\nformat binary_little_endian 1.0\n"
            header += f"element vertex {len(P)}\n"
            header += "".join(f"property float {name}\n" for name, _ in fields)
            header += "end_header\n"
            with open(tmp, "wb") as fh:
                fh.write(header.encode("ascii"))
                fh.write(rec.tobytes())
        else:
            raise ValueError(f"cannot write point cloud {path}: unsupported format {path.suffix!r}")
