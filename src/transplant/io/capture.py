"""Real captures as scans: capture file formats, depth cameras, and the conversion into the pipeline's frame.

Scan files are read through the libraries that keep each format:

* meshes (a volumetric-video or photogrammetry frame: OBJ, PLY with faces,
  glb/glTF, OFF, STL; anything trimesh reads): the mesh's vertices with
  its area-weighted vertex normals, turned outward on a closed mesh;
* PCL's PCD (ascii, binary, binary_compressed) through pypcd4: ``x, y, z``
  and ``normal_x, normal_y, normal_z`` when present;
* E57 through pye57: the points of every scan in the file in world
  coordinates (each scan's pose applied); normals (the ``nor:normalX``
  extension) when present, turned towards their scanner's position;
* LAS and LAZ through laspy (lazrs decompresses LAZ): ``X, Y, Z`` scaled,
  normals from extra dimensions named like ``NormalX``/``nx`` when present;
* CloudCompare's ASCII export (``.asc``, ``.csv``, or ``.txt``/``.xyz`` with
  a header line): comma, semicolon, tab or space separated, columns chosen
  by their header names (``X, Y, Z`` and ``Nx, Ny, Nz``), others ignored.

A file without normals gives ``normals=None``: they are estimated later.

A depth capture (:class:`DepthCameras`, :func:`read_depth_frame`) is a set of
16-bit depth images per frame, one per camera, with a JSON file of each
camera's intrinsics and camera-to-world pose. Each image is back-projected
and gets normals from its pixel neighbourhoods, turned towards its camera;
the cameras' points are fused into one cloud per frame.

:func:`convert` applies a dataset's ``crop``, ``unit`` and ``up_axis``
(:class:`transplant.settings.CaptureSettings`) to a frame's points.
"""

from __future__ import annotations

import json
import logging
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .meshio import PointSet
from ..settings import CaptureSettings, takes_settings

log = logging.getLogger(__name__)

#: scan suffixes read as meshes (a ``.ply`` with faces is one too, :func:`ply_has_faces`)
MESH_SCAN_SUFFIXES = {".obj", ".off", ".stl", ".glb", ".gltf"}
#: scan suffixes of point-cloud formats read here
CLOUD_SUFFIXES = {".pcd", ".e57", ".las", ".laz", ".asc", ".csv"}
#: text suffixes that may hold a CloudCompare ASCII export (with a header line)
TEXT_SUFFIXES = {".txt", ".xyz", ".asc", ".csv"}
SUFFIXES = MESH_SCAN_SUFFIXES | CLOUD_SUFFIXES

#: metres per unit of each ``unit`` setting
UNIT_METRES = {"mm": 1e-3, "cm": 1e-2, "m": 1.0, "in": 0.0254}

#: half width (pixels) of the window in which a depth image's normals are fitted: 3 x 3 pixels (on
#: the demo's depth images, 5 x 5 and 7 x 7 windows smooth its small-scale detail away and track worse)
NORMAL_WINDOW = 1
#: a neighbour whose depth differs from the pixel's by more than this many pixel footprints
#: (depth / focal length) lies across a depth edge and is left out of the pixel's normal fit
EDGE_FOOTPRINTS = 4.0


def _fail(path, what: str, exc: Exception | None, fix: str) -> ValueError:
    detail = f" ({str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__})" if exc is not None else ""
    return ValueError(f"scan {path}: {what}{detail}; {fix}")


def read_capture(path: str | os.PathLike) -> PointSet:
    """Read a scan file in one of the capture formats (dispatch by suffix and, for text, by header).

    Parameters
    ----------
    path : path-like
        A file with a suffix of :data:`SUFFIXES`, a ``.ply`` with faces, or
        a ``.txt``/``.xyz`` with a header line.

    Returns
    -------
    PointSet
        ``points`` (n, 3) float64 and ``normals`` (n, 3) float64 or None.

    Raises
    ------
    ValueError
        The file cannot be read as its format; the message names the file.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix in MESH_SCAN_SUFFIXES or suffix == ".ply":
        return read_mesh_scan(path)
    if suffix == ".pcd":
        return read_pcd(path)
    if suffix == ".e57":
        return read_e57(path)
    if suffix in (".las", ".laz"):
        return read_las(path)
    if suffix in TEXT_SUFFIXES:
        return read_ascii(path)
    raise ValueError(f"scan {path}: {path.suffix!r} is not a capture format; use one of {sorted(SUFFIXES)}")


def is_capture_file(path: str | os.PathLike) -> bool:
    """Whether :func:`read_capture` reads ``path`` (and not the plain PLY/XYZ/NPY reader of :mod:`transplant.io.meshio`)."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix in SUFFIXES:
        return True
    if suffix == ".ply":
        return ply_has_faces(path)
    if suffix in TEXT_SUFFIXES:
        return has_header(path)
    return False


def count_points(path: str | os.PathLike) -> int:
    """Points in a capture file, from its header where the format has one.

    Meshes: the vertex count (the file is read); PCD: ``POINTS``; E57: the
    scans' point counts; LAS/LAZ: the header's point count; ASCII: the data
    lines.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".pcd":
        with open(path, "rb") as fh:
            for line in fh.read(1 << 16).splitlines():
                tok = line.split()
                if tok[:1] == [b"POINTS"] and len(tok) == 2 and tok[1].isdigit():
                    return int(tok[1])
        raise _fail(path, "has no 'POINTS n' line in its header", None, "check that it is a PCL .pcd file")
    if suffix == ".e57":
        e57 = _open_e57(path)
        try:
            return sum(e57.get_header(k).point_count for k in range(e57.scan_count))
        finally:
            e57.close()
    if suffix in (".las", ".laz"):
        import laspy

        try:
            with laspy.open(str(path)) as fh:
                return int(fh.header.point_count)
        except Exception as exc:  # noqa: BLE001 - laspy raises several types on a bad header
            raise _fail(path, "is not a readable LAS/LAZ file", exc, "re-export it") from None
    if suffix in TEXT_SUFFIXES:
        with open(path, "rb") as fh:
            lines = sum(1 for line in fh if line.strip())
        return max(0, lines - (1 if has_header(path) else 0))
    return len(read_mesh_scan(path).points)


# --- meshes -----------------------------------------------------------------------------


def ply_has_faces(path: str | os.PathLike) -> bool:
    """Whether a PLY file's header announces at least one face (a mesh, not a point cloud)."""
    with open(path, "rb") as fh:
        head = fh.read(1 << 16)
    end = head.find(b"end_header")
    for line in head[: end if end >= 0 else len(head)].splitlines():
        tok = line.split()
        if len(tok) == 3 and tok[0] == b"element" and tok[1] == b"face" and tok[2].isdigit():
            return int(tok[2]) > 0
    return False


def read_mesh_scan(path: str | os.PathLike) -> PointSet:
    """A mesh file as a scan: its vertices and area-weighted vertex normals.

    Vertices at the same position are welded into one (the corners of an
    STL's separate triangles, the seams of a textured mesh), and vertices
    in no triangle are dropped (they have no normal). On a closed
    mesh (every edge shared by two triangles) whose triangles enclose a
    negative volume, the normals are flipped so that they point outward; on
    an open mesh they follow the triangles' winding. A file with several
    meshes (a glb scene) gives all of them, placed by the scene's transforms.

    Parameters
    ----------
    path : path-like
        Any mesh trimesh reads: OBJ, PLY, glb/glTF, OFF, STL, ...

    Returns
    -------
    PointSet
        ``points`` (n, 3) and unit ``normals`` (n, 3).
    """
    import trimesh

    from ..geometry.mesh import vertex_normals

    path = Path(path)
    try:
        tm = trimesh.load(str(path), process=False, maintain_order=True, force="mesh")
    except Exception as exc:  # noqa: BLE001 - the loaders raise many exception types
        raise _fail(path, "could not be read as a mesh", exc, f"check that it is a valid {path.suffix} file") from None
    V = np.asarray(getattr(tm, "vertices", np.zeros((0, 3))), dtype=np.float64)
    F = np.asarray(getattr(tm, "faces", np.zeros((0, 3))), dtype=np.int64)
    if len(V) == 0 or F.ndim != 2 or len(F) == 0:
        raise _fail(path, "has no triangles", None, "a mesh scan needs faces (or give a point cloud format)")
    # one vertex per position: an STL's triangle soup and the seams of a textured mesh are welded
    V, inverse = np.unique(V, axis=0, return_inverse=True)
    F = inverse.reshape(-1)[F]
    N = vertex_normals(V, F)
    if _closed(F) and _signed_volume(V, F) < 0:
        N = -N
    length = np.linalg.norm(N, axis=1)
    keep = length > 1e-12 * max(float(np.ptp(V, axis=0).max()), 1e-300) ** 2
    if not keep.all():
        log.info("scan %s: %d of %d vertices are in no triangle of non-zero area; left out", path, int((~keep).sum()), len(V))
    return PointSet(np.ascontiguousarray(V[keep]), np.ascontiguousarray(N[keep] / length[keep, None]))


def _closed(F: np.ndarray) -> bool:
    """Every undirected edge of ``F`` (m, 3) is shared by exactly two triangles."""
    E = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    _, counts = np.unique(E, axis=0, return_counts=True)
    return bool((counts == 2).all())


def _signed_volume(V: np.ndarray, F: np.ndarray) -> float:
    """Volume enclosed by the triangles (positive when they wind counter-clockwise seen from outside)."""
    A, B, C = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    c = V.mean(axis=0)  # about the centroid: no cancellation far from the origin
    return float(np.einsum("ij,ij->i", A - c, np.cross(B - c, C - c)).sum() / 6.0)


# --- point-cloud formats ---------------------------------------------------------------


def read_pcd(path: str | os.PathLike) -> PointSet:
    """A PCL ``.pcd`` file (ascii, binary or binary_compressed) through pypcd4.

    Returns
    -------
    PointSet
        ``x, y, z``; normals from ``normal_x, normal_y, normal_z`` when the
        file has them.
    """
    from pypcd4 import PointCloud

    path = Path(path)
    try:
        pc = PointCloud.from_path(path)
        fields = tuple(pc.fields)
    except Exception as exc:  # noqa: BLE001 - pypcd4 raises validation and parse errors
        raise _fail(path, "is not a readable PCD file", exc, "check that it is a PCL .pcd file (header FIELDS ... DATA)") from None
    if not {"x", "y", "z"} <= set(fields):
        raise _fail(path, f"has no x, y, z fields (it has {', '.join(fields)})", None, "export the point positions")
    P = np.asarray(pc.numpy(("x", "y", "z")), dtype=np.float64).reshape(-1, 3)
    names = ("normal_x", "normal_y", "normal_z")
    N = np.asarray(pc.numpy(names), dtype=np.float64).reshape(-1, 3) if set(names) <= set(fields) else None
    return PointSet(P, N)


def _open_e57(path: Path):
    import pye57

    try:
        return pye57.E57(str(path))
    except Exception as exc:  # noqa: BLE001 - libE57 raises its own exception type
        raise _fail(path, "is not a readable E57 file", exc, "re-export it as E57 (ASTM E2807)") from None


#: point fields of the E57 normals extension (``nor`` namespace)
E57_NORMALS = ("nor:normalX", "nor:normalY", "nor:normalZ")


def read_e57(path: str | os.PathLike) -> PointSet:
    """Every scan of an E57 file, in world coordinates, through pye57.

    Each scan's pose (rotation and translation) is applied. Normals are
    read when every scan carries the normals extension (``nor:normalX``,
    ``nor:normalY``, ``nor:normalZ``, as CloudCompare writes), rotated by
    the scan's pose and turned towards the scan's position (the scanner);
    otherwise ``normals`` is None.
    """
    path = Path(path)
    e57 = _open_e57(path)
    try:
        if e57.scan_count == 0:
            raise _fail(path, "holds no scan", None, "export at least one point cloud into it")
        points, normals = [], []
        for k in range(e57.scan_count):
            header = e57.get_header(k)
            try:
                data = e57.read_scan(k, ignore_missing_fields=True)
            except Exception as exc:  # noqa: BLE001
                raise _fail(path, f"scan {k} could not be read", exc, "re-export it with cartesian coordinates") from None
            P = np.column_stack([data["cartesianX"], data["cartesianY"], data["cartesianZ"]]).astype(np.float64)
            points.append(P)
            if normals is not None and all(f in header.point_fields for f in E57_NORMALS):
                N = _e57_normals(e57, header, k) @ header.rotation_matrix.T
                eye = np.asarray(header.translation, dtype=np.float64)
                flip = np.einsum("ij,ij->i", N, eye - P) < 0
                N[flip] *= -1.0
                normals.append(N)
            else:
                normals = None
    finally:
        e57.close()
    return PointSet(np.concatenate(points), None if normals is None else np.concatenate(normals))


def _e57_normals(e57, header, k: int) -> np.ndarray:
    """(n, 3) normals of scan ``k`` in the scan's own frame, rows of invalid points removed like ``read_scan`` does."""
    from pye57 import libe57

    n = header.point_count
    arrays, buffers = {}, libe57.VectorSourceDestBuffer()
    fields = list(E57_NORMALS) + (["cartesianInvalidState"] if "cartesianInvalidState" in header.point_fields else [])
    for name in fields:
        arrays[name] = np.empty(n, "b" if name == "cartesianInvalidState" else "d")
        buffers.append(libe57.SourceDestBuffer(e57.image_file, name, arrays[name], n, True, True))
    header.points.reader(buffers).read()
    N = np.column_stack([arrays[f] for f in E57_NORMALS])
    if "cartesianInvalidState" in arrays:
        N = N[~arrays["cartesianInvalidState"].astype(bool)]
    return N


#: normal dimension names found in LAS extra bytes and ASCII headers, lower-cased, per axis
NORMAL_NAMES = (
    ("nx", "normalx", "normal_x", "nor_x", "normal x"),
    ("ny", "normaly", "normal_y", "nor_y", "normal y"),
    ("nz", "normalz", "normal_z", "nor_z", "normal z"),
)


def read_las(path: str | os.PathLike) -> PointSet:
    """A LAS or LAZ file through laspy (LAZ decompressed by lazrs).

    Returns
    -------
    PointSet
        The scaled and offset ``x, y, z``; normals from extra dimensions
        named ``NormalX``/``nx``/``normal_x`` (and Y, Z) when present.
    """
    import laspy

    path = Path(path)
    try:
        las = laspy.read(str(path))
    except Exception as exc:  # noqa: BLE001 - laspy raises several types
        raise _fail(path, "is not a readable LAS/LAZ file", exc, "re-export it (LAZ needs the lazrs package)") from None
    P = np.column_stack([np.asarray(las.x), np.asarray(las.y), np.asarray(las.z)]).astype(np.float64)
    extra = {name.lower(): name for name in las.point_format.extra_dimension_names}
    picked = [next((extra[a] for a in axis if a in extra), None) for axis in NORMAL_NAMES]
    N = np.column_stack([np.asarray(las[name], dtype=np.float64) for name in picked]) if all(picked) else None
    return PointSet(P, N)


def has_header(path: str | os.PathLike) -> bool:
    """Whether the first non-empty line of a text file is a header (not all numbers)."""
    line = _first_line(Path(path))
    tokens = line.lstrip("/").replace(",", " ").replace(";", " ").split()
    try:
        [float(t) for t in tokens]
    except ValueError:
        return True
    return "," in line or ";" in line  # numbers only, but separated as only an ASCII export is


def _first_line(path: Path) -> str:
    with open(path, "rb") as fh:
        for raw in fh:
            if raw.strip():
                return raw.decode("utf-8", errors="replace").strip()
    return ""


def ascii_columns(path: str | os.PathLike) -> tuple[str | None, list[int], list[int | None]]:
    """The separator and the X/Y/Z and normal columns of a CloudCompare ASCII file, from its header line.

    Returns
    -------
    sep : str or None
        ``,``, ``;``, tab, or None for spaces.
    xyz : list of 3 int
        Column indices of X, Y, Z.
    nrm : list of 3 (int or None)
        Column indices of Nx, Ny, Nz (None where absent).

    Raises
    ------
    ValueError
        No header line, or no X/Y/Z columns in it; the message names the file.
    """
    path = Path(path)
    header = _first_line(path)
    sep = next((s for s in (",", ";", "\t") if s in header), None)
    names = [n.strip().strip('"').lower() for n in (header.lstrip("/").split(sep) if sep else header.lstrip("/").split())]
    try:
        [float(n) for n in names]
        numeric = True
    except ValueError:
        numeric = False
    if numeric:
        raise _fail(path, "has no header line", None,
                    "export it with CloudCompare's 'columns title' header (e.g. '//X,Y,Z,Nx,Ny,Nz'), or give 3 or 6 columns separated by spaces")

    def column(*aliases):
        return next((k for k, n in enumerate(names) if n in aliases), None)

    xyz = [column(a, f"coord_{a}", f"point_{a}") for a in "xyz"]
    nrm = [column(*axis) for axis in NORMAL_NAMES]
    if None in xyz:
        raise _fail(path, f"has no X, Y and Z columns in its header {header!r}", None, "export the point coordinates with their column titles")
    return sep, xyz, nrm


def read_ascii(path: str | os.PathLike) -> PointSet:
    """CloudCompare's ASCII export: one header line, then one point per line.

    The separator (comma, semicolon, tab or spaces) is taken from the header
    line, which may start with ``//``. Columns are picked by name, case
    insensitively: ``X, Y, Z`` (also ``Coord_X``, ...) and, when all three
    are there, ``Nx, Ny, Nz`` (also ``Normal_X``, ...); other columns
    (colours, scalar fields) are ignored.

    Raises
    ------
    ValueError
        No header line, no X/Y/Z columns, or rows that are not numbers;
        the message names the file.
    """
    import pandas as pd

    path = Path(path)
    sep, xyz, nrm = ascii_columns(path)
    used = xyz + (nrm if None not in nrm else [])
    try:
        table = pd.read_csv(path, sep=sep if sep else r"\s+", header=None, skiprows=1, usecols=used, dtype=np.float64,
                            skip_blank_lines=True, engine="c")
    except Exception as exc:  # noqa: BLE001 - pandas parse errors
        raise _fail(path, "has rows that are not numbers in the X/Y/Z or normal columns", exc, "re-export it") from None
    P = table[xyz].to_numpy(dtype=np.float64)
    N = table[nrm].to_numpy(dtype=np.float64) if None not in nrm else None
    return PointSet(P, N)


# --- depth cameras ----------------------------------------------------------------------


@dataclass(frozen=True)
class DepthCamera:
    """A depth camera: pinhole intrinsics, depth scale and camera-to-world pose.

    The camera looks along its +z axis, x to the right of the image and y
    down it (the OpenCV convention). The centre of pixel (column ``u``, row
    ``v``) is at image coordinates (u, v); a pixel with raw value ``d`` > 0
    sees the point ``z = d * depth_scale``, ``x = (u - cx) z / fx``,
    ``y = (v - cy) z / fy`` in camera coordinates. A raw 0 is no measurement.

    Attributes
    ----------
    name : str
    fx, fy, cx, cy : float
        Focal lengths and principal point in pixels.
    width, height : int
        Image size in pixels.
    depth_scale : float
        Length (in the capture's unit) of one raw depth step.
    pose : (4, 4) float64
        Camera-to-world transform (rigid).
    """

    name: str
    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    depth_scale: float
    pose: np.ndarray

    @property
    def center(self) -> np.ndarray:
        """(3,) position of the camera in world coordinates."""
        return self.pose[:3, 3]

    def to_dict(self) -> dict:
        return {"fx": self.fx, "fy": self.fy, "cx": self.cx, "cy": self.cy, "width": self.width, "height": self.height,
                "depth_scale": self.depth_scale, "pose": np.asarray(self.pose).tolist()}


def load_cameras(path: str | os.PathLike) -> list[DepthCamera]:
    """The cameras of a depth capture's JSON file.

    The file holds ``{"depth_scale": s, "cameras": {name: {"fx", "fy",
    "cx", "cy", "width", "height", "pose", ["depth_scale"]}, ...}}``: a
    camera's own ``depth_scale`` wins over the top-level one; ``pose`` is
    the 4x4 camera-to-world matrix, row-major.

    Raises
    ------
    ValueError
        The file is missing or not JSON, a key is missing or not a number,
        or a pose is not a finite rigid 4x4 matrix; the message names the
        file and the camera.
    """
    path = Path(path)
    try:
        spec = json.loads(path.read_text())
    except OSError as exc:
        raise ValueError(f"depth cameras file {path} cannot be read ({exc.strerror}); fix the 'depth: cameras:' path") from None
    except ValueError as exc:
        raise ValueError(f"depth cameras file {path} is not JSON ({exc}); fix it") from None
    cams = spec.get("cameras") if isinstance(spec, dict) else None
    if not isinstance(cams, dict) or not cams:
        raise ValueError(f"depth cameras file {path} has no 'cameras' map (name -> fx, fy, cx, cy, width, height, pose); add it")
    out = []
    for name, c in cams.items():
        where = f"depth cameras file {path}, camera {name!r}"
        if not isinstance(c, dict):
            raise ValueError(f"{where}: expected an object with fx, fy, cx, cy, width, height, pose")
        scale = c.get("depth_scale", spec.get("depth_scale"))
        values = {}
        for key in ("fx", "fy", "cx", "cy", "width", "height"):
            v = c.get(key)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
                raise ValueError(f"{where}: '{key}' is {v!r}; give a number")
            values[key] = v
        if isinstance(scale, bool) or not isinstance(scale, (int, float)) or not scale > 0:
            raise ValueError(f"{where}: depth_scale is {scale!r}; give the length of one depth step (e.g. 0.001 for millimetres in metres)")
        if values["fx"] <= 0 or values["fy"] <= 0 or int(values["width"]) != values["width"] or int(values["height"]) != values["height"]:
            raise ValueError(f"{where}: fx and fy must be positive and width, height whole pixel counts")
        try:
            T = np.asarray(c.get("pose"), dtype=np.float64)
        except (TypeError, ValueError):
            T = np.empty(0)
        R = T[:3, :3] if T.shape == (4, 4) else None
        if R is None or not np.isfinite(T).all() or not np.allclose(T[3], [0, 0, 0, 1]) or not np.allclose(R @ R.T, np.eye(3), atol=1e-5) \
                or np.linalg.det(R) < 0:
            raise ValueError(f"{where}: 'pose' must be a finite rigid 4x4 camera-to-world matrix (rotation and translation, last row 0 0 0 1)")
        out.append(DepthCamera(str(name), float(values["fx"]), float(values["fy"]), float(values["cx"]), float(values["cy"]),
                               int(values["width"]), int(values["height"]), float(scale), T))
    return out


def write_cameras(path: str | os.PathLike, cameras: list[DepthCamera]) -> None:
    """Write a depth capture's cameras JSON (the layout :func:`load_cameras` reads), atomically."""
    from .meshio import atomic_path

    with atomic_path(path) as tmp, open(tmp, "w") as fh:
        json.dump({"cameras": {c.name: c.to_dict() for c in cameras}}, fh, indent=2)


def camera_images(pattern: str, frame: str, cameras: list[DepthCamera]) -> list[str]:
    """The depth image of each camera for ``frame``: ``pattern`` with ``{camera}`` and ``{frame}`` filled."""
    return [pattern.replace("{frame}", frame).replace("{camera}", c.name) for c in cameras]


#: Pillow modes of single-channel images of 16 bits or more
DEPTH_MODES = ("I;16", "I;16B", "I;16L", "I;16N", "I")


def check_depth_image(path: str | os.PathLike, cam: DepthCamera) -> tuple[int, int]:
    """The (width, height) of a depth image after checking its header: it exists, is 16-bit single-channel, of ``cam``'s size.

    Raises
    ------
    ValueError
        Naming the image (and its camera) when it is missing, unreadable,
        of another mode, or of another size than the camera's.
    """
    from PIL import Image

    path = Path(path)
    try:
        with Image.open(path) as im:  # reads the header only
            mode, size = im.mode, im.size
    except FileNotFoundError:
        raise ValueError(f"depth image {path} of camera {cam.name!r} does not exist; every camera needs an image for every frame") from None
    except PermissionError as exc:
        from .inputs import unreadable

        raise unreadable(path, exc, "depth image") from None
    except Exception as exc:  # noqa: BLE001 - Pillow raises several types on a bad file
        raise ValueError(f"depth image {path} could not be read ({exc}); write it as a 16-bit PNG") from None
    if mode not in DEPTH_MODES:
        raise ValueError(f"depth image {path} is a {mode} image; depth images must be 16-bit single-channel (PNG mode I;16)")
    if size != (cam.width, cam.height):
        raise ValueError(f"depth image {path} is {size[0]} x {size[1]} pixels but camera {cam.name!r} is {cam.width} x {cam.height}; fix the cameras file")
    return size


def read_depth_image(path: str | os.PathLike, cam: DepthCamera) -> np.ndarray:
    """The raw depth values (height, width) uint16 of a 16-bit PNG (or other 16-bit image Pillow reads).

    Raises
    ------
    ValueError
        The file is missing, not an image, not 16-bit single-channel, or
        not of the camera's size; the message names the file.
    """
    from PIL import Image

    path = Path(path)
    check_depth_image(path, cam)
    try:
        with Image.open(path) as im:
            mode = im.mode
            D = np.asarray(im)
    except Exception as exc:  # noqa: BLE001 - Pillow raises several types on a bad file
        raise ValueError(f"depth image {path} could not be read ({exc}); write it as a 16-bit PNG") from None
    if D.ndim != 2 or D.dtype.kind not in "ui" or D.dtype.itemsize < 2:
        raise ValueError(f"depth image {path} is a {mode} image; depth images must be 16-bit single-channel (PNG mode I;16)")
    return D.astype(np.uint16, copy=False)


def back_project(D: np.ndarray, cam: DepthCamera) -> tuple[np.ndarray, np.ndarray]:
    """Camera-space points of a depth image.

    Parameters
    ----------
    D : (h, w) int
        Raw depth values (0: no measurement).
    cam : DepthCamera

    Returns
    -------
    P : (h, w, 3) float64
        Points in camera coordinates (zero where invalid).
    valid : (h, w) bool
    """
    h, w = D.shape
    z = D.astype(np.float64) * cam.depth_scale
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    P = np.stack([(u - cam.cx) * z / cam.fx, (v - cam.cy) * z / cam.fy, z], axis=-1)
    return P, D > 0


def image_normals(P: np.ndarray, valid: np.ndarray, focal: float, *, window: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Normals of a depth image's points from their pixel neighbourhoods, facing the camera.

    Each pixel's normal is the direction of least spread (a plane fit) of
    the valid points in its ``(2 window + 1)^2`` neighbourhood whose depth
    is within :data:`EDGE_FOOTPRINTS` pixel footprints of its own, so a
    fit never spans a depth edge. It is turned towards the camera (the
    origin of camera coordinates).

    Parameters
    ----------
    P : (h, w, 3) float64
        Camera-space points (:func:`back_project`).
    valid : (h, w) bool
    focal : float
        Focal length in pixels (the footprint of a pixel at depth z is z / focal).
    window : int, optional
        Half width of the neighbourhood in pixels (default :data:`NORMAL_WINDOW`).

    Returns
    -------
    N : (h, w, 3) float64
        Unit normals (zero where there is none).
    ok : (h, w) bool
        Pixels with a normal: valid, with at least 5 neighbours in their fit
        that span a plane.
    """
    h, w = valid.shape
    z = P[..., 2]
    tol = EDGE_FOOTPRINTS * z / focal
    r = int(NORMAL_WINDOW if window is None else window)
    pad = ((r, r), (r, r))
    Pp = np.pad(P, pad + ((0, 0),))
    Vp = np.pad(valid, pad)
    count = np.zeros((h, w))
    s = np.zeros((h, w, 3))
    ss = np.zeros((h, w, 3, 3))
    for dv in range(-r, r + 1):
        for du in range(-r, r + 1):
            Q = Pp[r + dv: r + dv + h, r + du: r + du + w]
            use = Vp[r + dv: r + dv + h, r + du: r + du + w] & valid & (np.abs(Q[..., 2] - z) <= tol)
            Qc = np.where(use[..., None], Q - P, 0.0)  # about the centre pixel: no cancellation
            count += use
            s += Qc
            ss += Qc[..., :, None] * Qc[..., None, :]
    ok = valid & (count >= 5)
    n = np.maximum(count[ok], 1.0)
    mean = s[ok] / n[:, None]
    C = ss[ok] / n[:, None, None] - mean[:, :, None] * mean[:, None, :]
    evals, evecs = np.linalg.eigh(C)
    normal = evecs[:, :, 0]
    planar = evals[:, 1] > 1e-12 * np.maximum(evals[:, 2], 1e-300)  # the neighbours are not all on one line
    normal[np.einsum("ij,ij->i", normal, P[ok]) > 0] *= -1.0  # towards the camera at the origin
    N = np.zeros((h, w, 3))
    idx = np.flatnonzero(ok)
    keep = idx[planar]
    N.reshape(-1, 3)[keep] = normal[planar]
    ok_flat = np.zeros(h * w, dtype=bool)
    ok_flat[keep] = True
    return N, ok_flat.reshape(h, w)


def depth_points(D: np.ndarray, cam: DepthCamera) -> PointSet:
    """World points and normals of one depth image (pixels without a normal are left out)."""
    P, valid = back_project(D, cam)
    N, ok = image_normals(P, valid, 0.5 * (cam.fx + cam.fy))
    R, t = cam.pose[:3, :3], cam.pose[:3, 3]
    return PointSet(P[ok] @ R.T + t, N[ok] @ R.T)


def read_depth_frame(pattern: str, frame: str, cameras: list[DepthCamera]) -> PointSet:
    """One frame of a depth capture: every camera's image back-projected, with normals, fused.

    Parameters
    ----------
    pattern : str
        Path of the images with ``{camera}`` and ``{frame}`` placeholders.
    frame : str
    cameras : list of DepthCamera
        From :func:`load_cameras`.

    Returns
    -------
    PointSet
        Points (n, 3) and unit normals (n, 3), facing the camera that saw
        each point, in camera order.

    Raises
    ------
    ValueError
        An image is missing or unreadable (naming it), or no camera measured
        any point in this frame.
    """
    parts = [depth_points(read_depth_image(path, cam), cam) for path, cam in zip(camera_images(pattern, frame, cameras), cameras)]
    P = np.concatenate([p.points for p in parts])
    if len(P) == 0:
        raise ValueError(f"frame {frame} of depth images {pattern}: no camera measured a point (every pixel is 0); remove the frame")
    return PointSet(P, np.concatenate([p.normals for p in parts]))


# --- conversion into the pipeline's frame -----------------------------------------------

#: unit vector of each ``up_axis`` value
AXES = {"X": (1.0, 0.0, 0.0), "Y": (0.0, 1.0, 0.0), "Z": (0.0, 0.0, 1.0), "-X": (-1.0, 0.0, 0.0), "-Y": (0.0, -1.0, 0.0), "-Z": (0.0, 0.0, -1.0)}


def up_rotation(up: str, to: str) -> np.ndarray:
    """The (3, 3) rotation turning axis ``up`` onto axis ``to`` (a quarter or half turn about a coordinate axis).

    Examples
    --------
    >>> up_rotation("Z", "Y") @ [0.0, 0.0, 1.0]
    array([0., 1., 0.])
    """
    a, b = np.asarray(AXES[up]), np.asarray(AXES[to])
    if np.allclose(a, b):
        return np.eye(3)
    if np.allclose(a, -b):  # half turn about the first coordinate axis orthogonal to both
        k = next(i for i in range(3) if a[i] == 0)
        R = -np.eye(3)
        R[k, k] = 1.0
        return R
    axis = np.cross(a, b)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + K + K @ K  # Rodrigues for a quarter turn


@takes_settings(CaptureSettings)
def convert(
    ps: PointSet,
    *,
    to_up_axis: str = "Y",
    meters_per_unit: float = 1.0,
    source: str = "scan",
    settings: CaptureSettings | None = None,
) -> PointSet:
    """A capture's points in the pipeline's frame: cropped, scaled to its unit and turned to its up axis.

    Parameters
    ----------
    ps : PointSet
    to_up_axis : {'Y', 'Z'}
        The pipeline's up axis (the export's ``up_axis``).
    meters_per_unit : float
        The pipeline's unit (the export's ``meters_per_unit``).
    source : str
        Name of the scan, for messages.
    settings : transplant.settings.CaptureSettings, optional
        The capture's settings (default ``CaptureSettings()``); the
        conversion reads (``frames`` and ``stride`` choose the frames
        elsewhere):

        crop : [[x0, y0, z0], [x1, y1, z1]], optional
            Keep the points inside this box, in the capture's own coordinates
            and unit (before scaling and turning).
        unit : {'mm', 'cm', 'm', 'in'}, optional
            The capture's unit: coordinates are scaled to units of
            ``meters_per_unit`` metres.
        up_axis : {'X', 'Y', 'Z', '-X', '-Y', '-Z'}, optional
            The capture's up direction: it is turned onto ``to_up_axis``.

    Returns
    -------
    PointSet

    Raises
    ------
    ValueError
        No point is inside the crop box (naming the scan, the box and the
        points' bounds).
    """
    crop, unit, up_axis = settings.crop, settings.unit, settings.up_axis
    P, N = ps.points, ps.normals
    if crop is not None:
        lo, hi = np.asarray(crop, dtype=np.float64)
        inside = ((P >= lo) & (P <= hi)).all(axis=1)
        if not inside.any():
            raise ValueError(
                f"scan {source}: no point is inside the crop box {np.asarray(crop).tolist()} (the points span "
                f"{P.min(axis=0).tolist()} .. {P.max(axis=0).tolist()}); fix 'crop:' (it is in the scan files' coordinates)"
            )
        P, N = P[inside], (None if N is None else N[inside])
    if unit is not None:
        P = P * (UNIT_METRES[unit] / meters_per_unit)
    if up_axis is not None:
        R = up_rotation(up_axis, to_up_axis)
        P = P @ R.T
        N = None if N is None else N @ R.T
    return PointSet(np.ascontiguousarray(P), None if N is None else np.ascontiguousarray(N))
