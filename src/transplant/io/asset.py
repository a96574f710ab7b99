"""The target asset as it was given: its file's vertices, face corners, material and texture.

A textured mesh stores more than positions and triangles. Its UVs and
normals belong to face *corners*: at a UV seam one vertex has two UVs (an
OBJ's ``f v/vt/vn`` corners), or the file repeats the vertex once per side
of the seam (PLY, glTF and glb as DCC tools export them). :class:`Asset`
keeps the file's own layout,

- ``V`` (n, 3): the file's vertices in its order (OBJ: its ``v`` lines;
  PLY, OFF: its vertex element; glTF/glb: its primitives' vertices; STL:
  one vertex per distinct position in the order of first use, as STL
  importers build it);
- ``F`` (m, 3): its triangles (polygons split into fans ``0, k, k + 1``);
- ``uv`` (m, 3, 2) and ``normals`` (m, 3, 3): per-corner UVs and normals;
- ``material``: the base colour and base-colour texture;

and the *weld* used for the computation: vertices at the same position
(within ``tolerance`` times the bounding-box diagonal) on open edges, the
two sides of a seam or an STL's separate triangles, are one vertex of the
mesh that is fitted, registered and deformed (:meth:`Asset.mesh`), and
every result is written back in the file's layout (:meth:`Asset.unweld`),
so both sides of a seam get the same position and the seam cannot open.
Coincident vertices inside the surface (no open edge) are not welded.

Per-frame normals (:meth:`Asset.frame_normals`) are smooth, area-weighted
normals of the welded mesh when the file has none; the file's own corner
normals are carried along by each triangle's deformation (the inverse
transpose of its deformation gradient) and averaged over the corners that
share a vertex and a normal in the file, so smooth stays smooth and a hard
edge stays hard.

:func:`read_asset` reads OBJ (with its MTL file) by its own parser, every
other format through trimesh (material and texture from trimesh's visual).
"""

from __future__ import annotations

import io
import logging
import os
from pathlib import Path
from typing import NamedTuple

import numpy as np

log = logging.getLogger(__name__)

__all__ = ["Material", "ObjData", "Asset", "Corners", "read_obj", "read_asset", "asset_of_arrays", "weld_vertices", "WELD_TOLERANCE"]

#: vertices closer than this fraction of the bounding-box diagonal are welded
WELD_TOLERANCE = 1e-6

#: image formats glTF takes as they are; others are converted to PNG
_MIME = {".png": "image/png", ".jpg": "image/jpeg", ".jpeg": "image/jpeg"}


class Material(NamedTuple):
    """A surface's base colour and base-colour texture.

    Attributes
    ----------
    name : str
    base_color : (4,) float
        RGBA factor in [0, 1] (OBJ ``Kd`` and ``d``; glTF ``baseColorFactor``).
    texture : bytes or None
        The base-colour image, PNG or JPEG.
    mime : str or None
        ``'image/png'`` or ``'image/jpeg'``.
    """

    name: str
    base_color: tuple
    texture: bytes | None = None
    mime: str | None = None

    @property
    def texture_suffix(self) -> str:
        """``.png`` or ``.jpg``: the suffix of the texture's file."""
        return ".jpg" if self.mime == "image/jpeg" else ".png"


class ObjData(NamedTuple):
    """What an OBJ file holds, per vertex and per face corner.

    Attributes
    ----------
    V : (n, 3) float64
        The ``v`` lines, in order.
    F : (m, 3) int64
        Triangles; a polygon of k sides is the fan ``(0, j, j + 1)``.
    uv : (m, 3, 2) float64 or None
        Each corner's ``vt`` (None when no face refers to one).
    normals : (m, 3, 3) float64 or None
        Each corner's ``vn`` (None unless every corner has one).
    colors : (n, 3) float64 or None
        Vertex colours of ``v x y z r g b`` lines.
    material : Material or None
        The material of the first ``usemtl`` found in its ``mtllib``.
    polygons : int
        Number of ``f`` lines.
    """

    V: np.ndarray
    F: np.ndarray
    uv: np.ndarray | None
    normals: np.ndarray | None
    colors: np.ndarray | None
    material: Material | None
    polygons: int


class Corners(NamedTuple):
    """The asset's corners as vertices that each hold one position, UV and normal (glTF's layout).

    Attributes
    ----------
    vertex : (k, ) int64
        The file vertex of each split vertex (sorted, so a file with one UV
        and normal per vertex keeps its vertices and their order).
    F : (m, 3) int64
        Triangles over the split vertices.
    corner : (k, ) int64
        One flat corner index (``3 * face + j``) of each split vertex.
    """

    vertex: np.ndarray
    F: np.ndarray
    corner: np.ndarray


class Asset(NamedTuple):
    """A target mesh in its file's own layout, with its weld for the computation.

    Attributes
    ----------
    path : str
        The file (for messages).
    V : (n, 3) float64
        Vertices in the file's order.
    F : (m, 3) int64
        Triangles.
    uv : (m, 3, 2) float64 or None
        Per-corner texture coordinates, origin at the image's bottom left.
    normals : (m, 3, 3) float64 or None
        The file's per-corner unit normals (None when it has none).
    material : Material or None
    weld : (n,) int64
        The welded vertex of each file vertex, numbered in order of first
        appearance; the identity when nothing is welded.
    """

    path: str
    V: np.ndarray
    F: np.ndarray
    uv: np.ndarray | None
    normals: np.ndarray | None
    material: Material | None
    weld: np.ndarray

    @property
    def n_welded(self) -> int:
        """Number of vertices of the welded mesh."""
        return int(self.weld.max()) + 1 if len(self.weld) else 0

    @property
    def welded(self) -> bool:
        """Whether any two file vertices are one vertex of the computation."""
        return self.n_welded < len(self.V)

    def mesh(self):
        """The welded mesh the workflow computes on, a :class:`transplant.io.meshio.Mesh`.

        Triangles the weld collapses (two corners on one vertex) are left
        out. Without anything to weld, it is ``V`` and ``F`` themselves.
        """
        from .meshio import Mesh

        if not self.welded:
            return Mesh(self.V, self.F)
        F = self.weld[self.F]
        keep = (F[:, 0] != F[:, 1]) & (F[:, 1] != F[:, 2]) & (F[:, 2] != F[:, 0])
        return Mesh(self.V[_first_members(self.weld, self.n_welded)], F[keep])

    def unweld(self, W: np.ndarray) -> np.ndarray:
        """Positions of the welded mesh, ``(n_welded, 3)``, in the file's layout ``(n, 3)``.

        Raises
        ------
        ValueError
            When ``W`` does not have one row per welded vertex.
        """
        W = np.asarray(W, dtype=np.float64)
        if W.shape != (self.n_welded, 3):
            raise ValueError(
                f"positions of shape {W.shape} for target {self.path}, whose welded mesh has {self.n_welded} vertices; "
                "pass positions computed on Asset.mesh()"
            )
        return W if not self.welded else W[self.weld]

    def frame_normals(self, V: np.ndarray) -> np.ndarray:
        """Unit per-corner normals (m, 3, 3) of the asset posed with file-order positions ``V`` (n, 3).

        At the rest positions they are the file's normals (or the smooth
        normals of the welded mesh when the file has none). For many frames
        use :meth:`normals_of_frames`, which prepares the groups once.
        """
        return self.normals_of_frames()(V)

    def normals_of_frames(self):
        """A function ``V (n, 3) -> (m, 3, 3)`` giving :meth:`frame_normals`, prepared once for many frames."""
        return _FrameNormals(self)

    def _normal_groups(self) -> np.ndarray:
        """(3m,) group of each corner: corners on one welded vertex with one normal in the file."""
        q = np.round(self.normals.reshape(-1, 3) * 1e6).astype(np.int64)
        key = np.column_stack([self.weld[self.F].ravel(), q])
        _, group = np.unique(key, axis=0, return_inverse=True)
        return group.ravel()

    def corners(self) -> Corners:
        """Split vertices with one position, UV and normal each (glTF's layout), see :class:`Corners`."""
        cols = [self.F.ravel()[:, None]]
        if self.uv is not None:
            cols.append(np.ascontiguousarray(self.uv.reshape(-1, 2)).view(np.int64))
        if self.normals is not None:
            cols.append(self._normal_groups()[:, None])
        key = np.hstack(cols)
        _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
        return Corners(self.F.ravel()[first], inverse.reshape(-1, 3).astype(np.int64), first.astype(np.int64))


class _FrameNormals:
    """Per-corner normals of posed copies of an asset (see :meth:`Asset.frame_normals`)."""

    def __init__(self, asset: Asset):
        self.asset = asset
        self.F = asset.mesh().F
        self.first = _first_members(asset.weld, asset.n_welded)
        self.corner_vertex = asset.weld[asset.F]
        if asset.normals is not None:
            self.group = asset._normal_groups()
            self.D0t = np.transpose(_face_frames(asset.V, asset.F), (0, 2, 1))
            self.rhs = np.einsum("fij,fcj->fci", self.D0t, asset.normals)  # D0^T n per corner

    def smooth(self, V: np.ndarray) -> np.ndarray:
        from ..geometry.mesh import vertex_normals

        return _unit(vertex_normals(V[self.first], self.F))[self.corner_vertex]

    def __call__(self, V: np.ndarray) -> np.ndarray:
        a = self.asset
        V = np.asarray(V, dtype=np.float64)
        if V.shape != a.V.shape:
            raise ValueError(f"positions of shape {V.shape} for target {a.path}, which has {len(a.V)} vertices; pass (n, 3) in its vertex order")
        if a.normals is None:
            return self.smooth(V)
        # the file's normals carried by each face's deformation gradient J: n' ~ J^-T n = D'^-T D^T n
        D1 = _face_frames(V, a.F)
        area = np.linalg.norm(np.cross(V[a.F[:, 1]] - V[a.F[:, 0]], V[a.F[:, 2]] - V[a.F[:, 0]]), axis=1)
        ok = area > 0
        out = np.zeros_like(a.normals)
        if ok.any():
            Dt = np.transpose(D1[ok], (0, 2, 1))
            out[ok] = np.linalg.solve(Dt[:, None], self.rhs[ok][..., None])[..., 0]
        out = _unit(out) * area[:, None, None]
        acc = np.zeros((self.group.max() + 1, 3))
        np.add.at(acc, self.group, out.reshape(-1, 3))
        N = _unit(acc)[self.group].reshape(-1, 3, 3)
        bad = np.linalg.norm(N, axis=2) < 0.5  # only degenerate triangles around it: the smooth normal
        if bad.any():
            N[bad] = self.smooth(V)[bad]
        return N


def _unit(N: np.ndarray) -> np.ndarray:
    length = np.linalg.norm(N, axis=-1, keepdims=True)
    return np.divide(N, length, out=np.zeros_like(N), where=length > 0)


def _face_frames(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """(m, 3, 3): the columns of each triangle's two edges and its unit normal."""
    e1, e2 = V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]
    return np.stack([e1, e2, _unit(np.cross(e1, e2))], axis=2)


def _first_members(weld: np.ndarray, count: int) -> np.ndarray:
    """The lowest file vertex of each welded vertex."""
    first = np.full(count, len(weld), dtype=np.int64)
    np.minimum.at(first, weld, np.arange(len(weld)))
    return first


def weld_vertices(V: np.ndarray, F: np.ndarray, tolerance: float = WELD_TOLERANCE) -> np.ndarray:
    """The weld map of a mesh split along seams: one index per vertex, numbered by first appearance.

    Vertices on open edges (an edge of one triangle only) that lie within
    ``tolerance`` times the bounding-box diagonal of each other (or are
    joined by a chain of such pairs) get one index; every other vertex its
    own. Without any such pair the map is the identity.

    Parameters
    ----------
    V : (n, 3) float
    F : (m, 3) int
    tolerance : float
        Relative to the bounding-box diagonal; 0 welds equal positions only.

    Returns
    -------
    (n,) int64

    Examples
    --------
    >>> V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0.0]])
    >>> weld_vertices(V, np.array([[0, 1, 2], [3, 5, 4]])).tolist()
    [0, 1, 2, 1, 2, 3]
    """
    from scipy.spatial import cKDTree

    from ..geometry.mesh import bbox_diagonal, boundary_vertices

    V = np.asarray(V, dtype=np.float64)
    n = len(V)
    identity = np.arange(n, dtype=np.int64)
    open_ = np.flatnonzero(boundary_vertices(F, n))
    if len(open_) < 2:
        return identity
    r = float(tolerance) * bbox_diagonal(V)
    if r > 0:
        pairs = cKDTree(V[open_]).query_pairs(r, output_type="ndarray")
    else:
        _, inv, cnt = np.unique(V[open_], axis=0, return_inverse=True, return_counts=True)
        inv = inv.ravel()
        order = np.argsort(inv, kind="stable")
        same = inv[order[1:]] == inv[order[:-1]]
        pairs = np.column_stack([order[:-1][same], order[1:][same]])
    if len(pairs) == 0:
        return identity
    # union-find over the pairs (connected components of the 'same position' graph)
    parent = identity.copy()
    a, b = open_[pairs[:, 0]], open_[pairs[:, 1]]
    while True:
        ra, rb = parent[a], parent[b]
        lo, hi = np.minimum(ra, rb), np.maximum(ra, rb)
        if (lo == hi).all():
            break
        np.minimum.at(parent, hi, lo)
        while True:  # path halving until every vertex points at a root
            nxt = parent[parent]
            if (nxt == parent).all():
                break
            parent = nxt
    roots, weld = np.unique(parent, return_inverse=True)  # roots are the lowest members: order of first appearance
    return weld.astype(np.int64)


# --------------------------------------------------------------------------- OBJ


def _obj_index(token: str, count: int, path: Path, line: int) -> int:
    i = int(token)
    k = i - 1 if i > 0 else count + i
    if not 0 <= k < count or i == 0:
        raise ValueError(f"mesh file {path}, line {line}: index {i} refers to none of the {count} entries before it; the file is damaged, re-export it")
    return k


def read_obj(path: str | os.PathLike) -> ObjData:
    """Read an OBJ file with its per-corner UVs and normals and its material.

    Fields may be separated by spaces or tabs; indices may be negative
    (relative); ``v`` lines may carry an RGB colour. Groups and objects are
    read as one mesh. The material is that of the first ``usemtl`` whose
    definition the ``mtllib`` files hold (``Kd``, ``d`` and ``map_Kd``).

    Parameters
    ----------
    path : path-like

    Returns
    -------
    ObjData

    Raises
    ------
    ValueError
        A number that is not one, or an index out of range; the message
        names the file and the line.
    """
    path = Path(path)
    v, vt, vn, colors = [], [], [], []
    faces, fuv, fnormal = [], [], []
    libs, used = [], []
    polygons = 0
    missing_vt = missing_vn = False
    with open(path, "r", encoding="utf-8", errors="replace") as fh:
        for lineno, raw in enumerate(fh, 1):
            tok = raw.split()
            if not tok or tok[0].startswith("#"):
                continue
            kind = tok[0]
            try:
                if kind == "v":
                    v.append((float(tok[1]), float(tok[2]), float(tok[3])))
                    if len(tok) >= 7:
                        colors.append((float(tok[4]), float(tok[5]), float(tok[6])))
                elif kind == "vt":
                    vt.append((float(tok[1]), float(tok[2]) if len(tok) > 2 else 0.0))
                elif kind == "vn":
                    vn.append((float(tok[1]), float(tok[2]), float(tok[3])))
                elif kind == "f":
                    corners = [c.split("/") for c in tok[1:]]
                    if len(corners) < 3:
                        continue
                    polygons += 1
                    iv = [_obj_index(c[0], len(v), path, lineno) for c in corners]
                    it = [_obj_index(c[1], len(vt), path, lineno) if len(c) > 1 and c[1] else -1 for c in corners]
                    iN = [_obj_index(c[2], len(vn), path, lineno) if len(c) > 2 and c[2] else -1 for c in corners]
                    missing_vt |= -1 in it
                    missing_vn |= -1 in iN
                    for j in range(1, len(iv) - 1):
                        faces.append((iv[0], iv[j], iv[j + 1]))
                        fuv.append((it[0], it[j], it[j + 1]))
                        fnormal.append((iN[0], iN[j], iN[j + 1]))
                elif kind == "mtllib":
                    libs.append(raw.strip()[len("mtllib"):].strip())
                elif kind == "usemtl" and len(tok) > 1:
                    used.append(raw.strip()[len("usemtl"):].strip())
            except (ValueError, IndexError) as exc:
                if isinstance(exc, ValueError) and str(exc).startswith("mesh file"):
                    raise
                raise ValueError(f"mesh file {path}, line {lineno}: cannot read {raw.strip()[:60]!r} ({exc}); the file is damaged, re-export it") from None
    V = np.array(v, dtype=np.float64).reshape(-1, 3)
    F = np.array(faces, dtype=np.int64).reshape(-1, 3)
    uv = None
    T = np.array(fuv, dtype=np.int64).reshape(-1, 3)
    if len(vt) and (T >= 0).any():
        if missing_vt:
            log.warning("mesh file %s: some face corners have no texture coordinate; they get (0, 0)", path)
        uv = np.vstack([np.array(vt, dtype=np.float64), np.zeros((1, 2))])[T]  # -1: the (0, 0) row
    normals = None
    Nn = np.array(fnormal, dtype=np.int64).reshape(-1, 3)
    if len(vn) and len(Nn) and not missing_vn:
        normals = _unit(np.array(vn, dtype=np.float64)[Nn])
        if (np.linalg.norm(normals, axis=2) == 0).any():
            log.warning("mesh file %s: some vn normals have zero length; its normals are left out (smooth normals are computed)", path)
            normals = None
    C = np.array(colors, dtype=np.float64) if colors and len(colors) == len(v) else None
    return ObjData(V, F, uv, normals, C, _obj_material(path, libs, used), polygons)


def _obj_material(path: Path, libs: list, used: list) -> Material | None:
    """The first used material defined in the OBJ's MTL files, or None."""
    if not libs or not used:
        return None
    defs: dict = {}
    for lib in libs:
        mtl = path.parent / lib
        if not mtl.is_file():
            log.warning("mesh file %s: its material library %s is missing; the export has no material (put it beside the OBJ)", path, mtl)
            continue
        current = None
        for raw in mtl.read_text(encoding="utf-8", errors="replace").splitlines():
            tok = raw.split()
            if not tok:
                continue
            if tok[0] == "newmtl":
                current = raw.strip()[len("newmtl"):].strip()
                defs[current] = {"Kd": (0.8, 0.8, 0.8), "d": 1.0, "map": None, "dir": mtl.parent}
            elif current is None:
                continue
            elif tok[0] == "Kd" and len(tok) >= 4:
                defs[current]["Kd"] = tuple(float(x) for x in tok[1:4])
            elif tok[0] == "d" and len(tok) >= 2:
                defs[current]["d"] = float(tok[1])
            elif tok[0] == "Tr" and len(tok) >= 2:
                defs[current]["d"] = 1.0 - float(tok[1])
            elif tok[0] == "map_Kd" and len(tok) >= 2:
                defs[current]["map"] = tok[-1]  # options (-s, -o, ...) come before the file name
    names = [u for u in dict.fromkeys(used) if u in defs]
    if not names:
        return None
    if len(names) > 1:
        log.warning("mesh file %s uses %d materials (%s); the export carries the first, %r", path, len(names), ", ".join(names), names[0])
    d = defs[names[0]]
    texture = mime = None
    if d["map"]:
        image = d["dir"] / d["map"].replace("\\", "/")
        if image.is_file():
            texture, mime = _image_bytes(image.read_bytes(), image.suffix.lower(), image)
        else:
            log.warning("mesh file %s: its texture %s is missing; the export has no texture (put it beside the MTL file)", path, image)
    return Material(names[0], (*map(float, d["Kd"]), float(d["d"])), texture, mime)


def _image_bytes(data: bytes, suffix: str, source) -> tuple[bytes | None, str | None]:
    """(PNG or JPEG bytes, MIME type) of an image file's bytes; other formats converted to PNG."""
    if suffix in _MIME:
        return data, _MIME[suffix]
    try:
        from PIL import Image

        buf = io.BytesIO()
        Image.open(io.BytesIO(data)).save(buf, format="PNG")
    except Exception as exc:  # noqa: BLE001 - Pillow raises many exception types
        log.warning("texture %s could not be read (%s); the export has no texture (convert it to PNG)", source, exc)
        return None, None
    return buf.getvalue(), "image/png"


# --------------------------------------------------------------------------- any format


def _trimesh_material(tm) -> Material | None:
    """Material of a trimesh visual (glTF's PBR material or a simple one), or None."""
    mat = getattr(getattr(tm, "visual", None), "material", None)
    if mat is None:
        return None
    factor = getattr(mat, "baseColorFactor", None)
    image = getattr(mat, "baseColorTexture", None)
    if factor is None and image is None:
        factor, image = getattr(mat, "diffuse", None), getattr(mat, "image", None)
    color = (1.0, 1.0, 1.0, 1.0) if factor is None else tuple(float(x) for x in np.asarray(factor, dtype=np.float64).ravel()[:4])
    if factor is not None and np.asarray(factor).dtype.kind in "ui":
        color = tuple(c / 255.0 for c in color)
    if len(color) == 3:
        color = (*color, 1.0)
    if image is not None and image.size[0] * image.size[1] <= 4 and len(set(image.convert("RGBA").getdata())) == 1:
        if not hasattr(mat, "baseColorFactor"):
            return None  # trimesh's placeholder for a file with UVs and no material (a PLY without TextureFile)
        image = None
    texture = mime = None
    if image is not None:
        buf = io.BytesIO()
        image.save(buf, format="PNG")
        texture, mime = buf.getvalue(), "image/png"
    return Material(str(getattr(mat, "name", None) or "material"), color, texture, mime)


def _file_normals(tm) -> np.ndarray | None:
    """Per-vertex normals that the file itself holds (not ones trimesh would compute), or None."""
    N = tm._cache.cache.get("vertex_normals") if hasattr(tm, "_cache") else None
    if N is None or np.shape(N) != np.shape(tm.vertices):
        return None
    N = _unit(np.asarray(N, dtype=np.float64))
    return None if (np.linalg.norm(N, axis=1) == 0).any() else N


def read_asset(path: str | os.PathLike, *, attributes: bool = True, tolerance: float = WELD_TOLERANCE) -> Asset:
    """Read a target mesh as an :class:`Asset`: its layout, corners, material and weld.

    Parameters
    ----------
    path : path-like
        OBJ (with MTL and texture), PLY, OFF, STL, glTF or glb.
    attributes : bool
        Read the UVs, normals, material and texture too (the export needs
        them; the computation, which needs :meth:`Asset.mesh` only, does
        not).
    tolerance : float
        Weld tolerance relative to the bounding-box diagonal
        (:func:`weld_vertices`).

    Returns
    -------
    Asset

    Raises
    ------
    ValueError
        As :func:`transplant.io.meshio.read_mesh`, naming the file.
    """
    from .meshio import _load_mesh_file, read_mesh

    path = Path(path)
    m = read_mesh(path)  # validation with clear messages
    uv = normals = mat = None
    if attributes and path.suffix.lower() == ".obj":
        obj = read_obj(path)
        uv, normals, mat = obj.uv, obj.normals, obj.material
    elif attributes:
        tm = _load_mesh_file(path)
        per_vertex = getattr(tm.visual, "uv", None)
        if per_vertex is not None and np.shape(per_vertex) == (len(m.V), 2):
            uv = np.asarray(per_vertex, dtype=np.float64)[m.F]
        N = _file_normals(tm)
        normals = None if N is None else N[m.F]
        mat = _trimesh_material(tm)
    return Asset(str(path), m.V, m.F, uv, normals, mat, weld_vertices(m.V, m.F, tolerance))


def asset_of_arrays(V: np.ndarray, F: np.ndarray, uv: np.ndarray | None = None, name: str = "mesh") -> Asset:
    """An :class:`Asset` of arrays: per-vertex (n, 2) or per-corner (m, 3, 2) UVs, no material, welded."""
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    if uv is not None:
        uv = np.asarray(uv, dtype=np.float64)
        uv = uv[F] if uv.shape == (len(V), 2) else uv.reshape(len(F), 3, 2)
    return Asset(name, V, F, uv, None, None, weld_vertices(V, F))
