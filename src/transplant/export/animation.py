"""Animation files for other programs: OBJ rest pose, PC2, MDD, USD and glTF.

A mesh animation here is a rest mesh in its file's own layout (vertex
order, faces, per-corner UVs and normals, material and texture: a
:class:`transplant.io.asset.Asset`) plus ``T`` frames of vertex positions in
that vertex order: the transplanted target
(``results/{dataset}/transplant/{frame}.ply`` over the target mesh) or the
reconstructed source (``track/{frame}.ply`` over the template). The point
caches therefore drive the user's original file as well as ``rest.obj``.
:func:`export_animation` writes it as

- ``obj``, ``rest.obj``: the rest mesh, read by every DCC; the base the two
  point caches drive (with ``rest.mtl`` and the texture,
  ``texture.png`` or ``.jpg``, when the rest mesh has them);
- ``pc2``, ``animation.pc2``: Blender / 3ds Max point cache (Blender's Mesh
  Cache modifier);
- ``mdd``, ``animation.mdd``: LightWave / Blender MDD (Mesh Cache modifier);
- ``usd``, ``animation.usdc``: USD, a ``UsdGeom.Mesh`` with time-sampled
  points and normals, face-varying UVs and a ``UsdPreviewSurface`` material
  reading the texture beside it;
- ``glb``, ``animation.glb``: glTF 2.0 binary, one morph target (positions
  and normals) per frame and an animation of the weights, with the
  material and its texture embedded;
- ``glb-pca``, ``animation-pca.glb``: glTF 2.0 binary with K morph targets of
  a truncated SVD basis.

PC2, MDD, OBJ and USD store the coordinates as they are (USD records the up
axis and metres per unit as stage metadata). glTF is always +Y up and in
metres, so its positions are rotated (from +Z up) and scaled by
``meters_per_unit``.

The glTF with one morph target per frame grows as ``T * n * 12`` bytes; the
``glb-pca`` variant stores ``K`` basis targets of the displacement matrix
(its rank-K truncated SVD, the best rank-K approximation in the Frobenius
norm) and ``T * K`` animated weights, and reports its reconstruction error
(:class:`MorphBasis`).

From the command line (options: the :class:`~transplant.settings.ExportSettings`)::

    transplant export --rest target.ply --frames t/000.ply t/001.ply ... --out-dir export/target
"""

from __future__ import annotations

import json
import logging
import os
import re
import struct
import time
from pathlib import Path
from typing import NamedTuple, Sequence

import numpy as np

from ..io.asset import Asset, Material, asset_of_arrays, read_asset
from ..io.meshio import TEXT_DIGITS, atomic_path, read_mesh
from .._util.progress import Progress
from ..settings import ExportSettings, takes_settings

log = logging.getLogger("transplant")

__all__ = [
    "FORMATS",
    "DEFAULT_FORMATS",
    "FILENAMES",
    "Animation",
    "MorphBasis",
    "ExportResult",
    "load_animation",
    "write_rest_obj",
    "write_pc2",
    "write_mdd",
    "write_usd",
    "write_glb",
    "morph_basis",
    "to_gltf_space",
    "export_animation",
]

FILENAMES = {
    "obj": "rest.obj",
    "pc2": "animation.pc2",
    "mdd": "animation.mdd",
    "usd": "animation.usdc",
    "abc": "animation.abc",
    "glb": "animation.glb",
    "glb-pca": "animation-pca.glb",
}
FORMATS = tuple(FILENAMES)
#: stem of the base-colour texture written beside rest.obj and animation.usdc
TEXTURE_STEM = "texture"
DEFAULT_FORMATS = ("obj", "pc2", "mdd", "usd", "glb")
UP_AXES = ("Y", "Z")


class Animation(NamedTuple):
    """A mesh animation over one rest mesh.

    Attributes
    ----------
    rest : transplant.io.asset.Asset
        The rest mesh as :func:`transplant.io.asset.read_asset` reads it
        (vertex order, faces, per-corner UVs and normals, material).
    frames : (T, n, 3) float64
        Vertex positions per frame, in the rest mesh's vertex order.
    names : list of str
        Frame names (the frame files' stems).
    """

    rest: object
    frames: np.ndarray
    names: list


class MorphBasis(NamedTuple):
    """A rank-K basis of an animation's displacements from the rest pose.

    ``frames[t] ~ rest + sum_k weights[t, k] * targets[k]``.

    Attributes
    ----------
    targets : (K, n, 3) float64
        Basis displacements (the right singular vectors of the displacement
        matrix scaled by its singular values).
    weights : (T, K) float64
        Per-frame weights (its left singular vectors).
    rms_error : float
        Root mean square vertex error of the reconstruction over all frames,
        in the animation's units.
    max_error : float
        Largest vertex error of the reconstruction.
    """

    targets: np.ndarray
    weights: np.ndarray
    rms_error: float
    max_error: float


class ExportResult(NamedTuple):
    """What :func:`export_animation` wrote.

    Attributes
    ----------
    files : dict
        Format name to the written path.
    bytes : dict
        Format name to the file size in bytes.
    seconds : dict
        Format name to the writing time.
    basis : MorphBasis or None
        The ``glb-pca`` basis, when that format was written.
    """

    files: dict
    bytes: dict
    seconds: dict
    basis: MorphBasis | None


# --------------------------------------------------------------------------- input


def load_animation(rest_mesh_path: str | os.PathLike, frame_paths: Sequence[str | os.PathLike]) -> Animation:
    """Read a rest mesh and its frames, checking that they fit together.

    Parameters
    ----------
    rest_mesh_path : path-like
        The rest mesh (OBJ, PLY, OFF, STL, glTF, glb); its attributes are kept.
    frame_paths : sequence of path-like
        One mesh per frame with the rest mesh's vertex count and faces.

    Returns
    -------
    Animation

    Raises
    ------
    ValueError
        No frames, or a frame whose vertex count or faces differ from the
        rest mesh's; the message names the file.
    """
    from ..geometry.mesh import same_connectivity

    if len(frame_paths) == 0:
        raise ValueError(f"no frame files given for rest mesh {rest_mesh_path}; pass at least one frame mesh")
    rest = read_asset(rest_mesh_path)
    F, n = rest.F, len(rest.V)
    frames = np.empty((len(frame_paths), n, 3))
    progress = Progress(len(frame_paths), "export: read frame")
    for i, p in enumerate(frame_paths):
        m = read_mesh(p)
        if len(m.V) != n:
            raise ValueError(
                f"frame {p} has {len(m.V)} vertices but the rest mesh {rest_mesh_path} has {n}; "
                "export frames together with the mesh they were computed for (the target for transplant/, the template for track/)"
            )
        if not same_connectivity(m.V, m.F, rest.V, F):
            raise ValueError(f"frame {p} has other faces than the rest mesh {rest_mesh_path}; the frames must share its connectivity")
        frames[i] = m.V
        progress.step(Path(p).stem)
    return Animation(rest, frames, [Path(p).stem for p in frame_paths])


def _check_frames(frames: np.ndarray) -> np.ndarray:
    frames = np.asarray(frames, dtype=np.float64)
    if frames.ndim != 3 or frames.shape[2] != 3 or len(frames) == 0:
        raise ValueError(f"frames has shape {frames.shape}; expected (T, n, 3) with T >= 1")
    if not np.isfinite(frames).all():
        raise ValueError("frames contain NaN or infinite coordinates; check the frame meshes")
    return frames


# --------------------------------------------------------------------------- writers


def _write_texture(folder: Path, material: Material | None) -> str | None:
    """Write the material's texture as ``texture.png`` (or ``.jpg``) into ``folder``; its file name, or None."""
    if material is None or material.texture is None:
        return None
    name = TEXTURE_STEM + material.texture_suffix
    with atomic_path(folder / name) as tmp:
        Path(tmp).write_bytes(material.texture)
    return name


def _lines(prefix: str, A: np.ndarray, fmt: str) -> str:
    row = " ".join([fmt] * A.shape[1])
    return "".join(f"{prefix} {row % tuple(r)}\n" for r in A.tolist())


def write_rest_obj(path: str | os.PathLike, rest: Asset) -> None:
    """Write the rest mesh as OBJ in its file's vertex order, with per-corner UVs and normals and its material.

    Parameters
    ----------
    path : path-like
        Destination ``.obj``. With a material, ``<stem>.mtl`` goes beside
        it (``Kd``, ``d``, ``map_Kd``), and the texture as ``texture.png``
        (or ``.jpg``).
    rest : transplant.io.asset.Asset
        The ``v`` lines are its vertices in order, the ``f`` lines its
        triangles; each corner has its own ``vt`` and ``vn`` (the file's
        normals, or smooth normals of the welded mesh when it has none).
    """
    path = Path(path)
    N = rest.frame_normals(rest.V).reshape(-1, 3)
    vn, ni = np.unique(np.round(N, 9), axis=0, return_inverse=True)
    parts = ["# rest mesh, vertex order of " + Path(rest.path).name + "\n"]
    mat = rest.material
    if mat is not None:
        parts.append(f"mtllib {path.stem}.mtl\n")
    parts.append(_lines("v", rest.V, f"%.{TEXT_DIGITS}g"))
    corner = [(rest.F.ravel() + 1).astype(str)]
    if rest.uv is not None:
        vt, ti = np.unique(rest.uv.reshape(-1, 2), axis=0, return_inverse=True)
        parts.append(_lines("vt", vt, "%.9g"))
        corner.append((ti.ravel() + 1).astype(str))
    else:
        corner.append(np.full(len(corner[0]), ""))
    parts.append(_lines("vn", vn, "%.9g"))
    corner.append((ni.ravel() + 1).astype(str))
    if mat is not None:
        parts.append(f"usemtl {_mtl_name(mat)}\n")
    c = np.char.add(np.char.add(np.char.add(np.char.add(corner[0], "/"), corner[1]), "/"), corner[2]).reshape(-1, 3)
    parts.append("".join(f"f {a} {b} {d}\n" for a, b, d in c.tolist()))
    if mat is not None:
        texture = _write_texture(path.parent, mat)
        r, g, b, alpha = mat.base_color
        mtl = f"newmtl {_mtl_name(mat)}\nKd {r:.6g} {g:.6g} {b:.6g}\nd {alpha:.6g}\n"
        if texture:
            mtl += f"map_Kd {texture}\n"
        with atomic_path(path.parent / f"{path.stem}.mtl") as tmp:
            Path(tmp).write_text(mtl)
    with atomic_path(path) as tmp:
        Path(tmp).write_text("".join(parts))


def _mtl_name(material: Material) -> str:
    return "_".join(material.name.split()) or "material"


def write_pc2(path: str | os.PathLike, frames: np.ndarray, start_frame: float = 0.0, sample_rate: float = 1.0) -> None:
    """Write a PC2 point cache (Blender / 3ds Max).

    Layout, little-endian: ``char[12] 'POINTCACHE2\\0'``, ``int32`` version
    1, ``int32`` vertex count, ``float32`` start frame, ``float32`` sample
    rate (frames between samples), ``int32`` sample count; then ``float32``
    x, y, z per vertex per sample.

    Parameters
    ----------
    path : path-like
    frames : (T, n, 3) float
    start_frame : float
        Frame of the first sample.
    sample_rate : float
        Frames between samples.
    """
    frames = _check_frames(frames)
    T, n, _ = frames.shape
    header = struct.pack("<12siiffi", b"POINTCACHE2\0", 1, n, float(start_frame), float(sample_rate), T)
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        fh.write(header)
        fh.write(frames.astype("<f4").tobytes())


def write_mdd(path: str | os.PathLike, frames: np.ndarray, fps: float = 25.0) -> None:
    """Write an MDD point cache (LightWave / Blender).

    Layout, big-endian: ``int32`` frame count, ``int32`` vertex count, one
    ``float32`` time in seconds per frame (``k / fps``), then ``float32``
    x, y, z per vertex per frame.

    Parameters
    ----------
    path : path-like
    frames : (T, n, 3) float
    fps : float
        Frames per second, for the time column.
    """
    frames = _check_frames(frames)
    T, n, _ = frames.shape
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        fh.write(struct.pack(">ii", T, n))
        fh.write((np.arange(T) / float(fps)).astype(">f4").tobytes())
        fh.write(frames.astype(">f4").tobytes())


def write_usd(
    path: str | os.PathLike,
    frames: np.ndarray,
    faces: np.ndarray | None = None,
    uv: np.ndarray | None = None,
    fps: float = 25.0,
    start_frame: float = 0.0,
    up_axis: str = "Y",
    meters_per_unit: float = 1.0,
    name: str = "mesh",
    rest: np.ndarray | None = None,
    asset: Asset | None = None,
) -> None:
    """Write a USD crate file with one ``UsdGeom.Mesh`` whose points and normals are time-sampled.

    The stage has ``/Animation`` (an Xform, the default prim) holding the
    mesh ``/Animation/<name>``: triangle topology, ``subdivisionScheme =
    none``, ``points``, ``extent`` and ``primvars:normals`` sampled at time
    codes ``start_frame + k``, UVs as the ``primvars:st`` primvar. UVs and
    normals are face-varying and indexed (one value per distinct corner), so
    UV seams and hard edges are kept. With a material, ``/Animation/Looks``
    holds a ``UsdPreviewSurface`` bound to the mesh, its ``diffuseColor``
    read from the texture (written beside the file as ``texture.png`` or
    ``.jpg``) or set to the base colour. The stage's ``timeCodesPerSecond``
    and ``framesPerSecond`` are ``fps``, its start and end time codes span
    the frames, and ``upAxis`` and ``metersPerUnit`` are set.

    Parameters
    ----------
    path : path-like
        Destination, ``.usdc`` (crate) or ``.usda`` (text).
    frames : (T, n, 3) float
    faces : (m, 3) int, optional
        Needed without ``asset``.
    uv : (n, 2) or (m, 3, 2) float, optional
        Per-vertex or per-corner UVs, without ``asset``.
    fps : float
    start_frame : float
        Time code of the first frame.
    up_axis : {'Y', 'Z'}
    meters_per_unit : float
    name : str
        Name of the mesh prim (a valid USD identifier).
    rest : (n, 3) float, optional
        Default (untimed) value of ``points``; the first frame if omitted.
    asset : transplant.io.asset.Asset, optional
        The rest mesh with its corners, normals and material; gives the
        faces and UVs (``faces`` and ``uv`` are then ignored).
    """
    from pxr import Gf, Sdf, Usd, UsdGeom, Vt

    frames = _check_frames(frames)
    up_axis = _check_up_axis(up_axis)
    base = frames[0] if rest is None else np.asarray(rest, dtype=np.float64)
    if asset is None:
        asset = asset_of_arrays(base, faces, uv)
    faces = asset.F.astype(np.int32)
    corners = asset.corners()
    normals_of = asset.normals_of_frames()
    path = Path(path)

    def extent(V):
        return Vt.Vec3fArray([Gf.Vec3f(*map(float, V.min(0))), Gf.Vec3f(*map(float, V.max(0)))])

    def normals(V):  # one value per split vertex (corner)
        return Vt.Vec3fArray.FromNumpy(normals_of(V).reshape(-1, 3)[corners.corner].astype(np.float32))

    with atomic_path(path) as tmp:
        os.unlink(tmp)  # Sdf refuses to create a layer over an existing file
        stage = Usd.Stage.CreateNew(tmp)
        UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y if up_axis == "Y" else UsdGeom.Tokens.z)
        UsdGeom.SetStageMetersPerUnit(stage, float(meters_per_unit))
        stage.SetTimeCodesPerSecond(float(fps))
        stage.SetFramesPerSecond(float(fps))
        stage.SetStartTimeCode(float(start_frame))
        stage.SetEndTimeCode(float(start_frame + len(frames) - 1))
        root = UsdGeom.Xform.Define(stage, "/Animation")
        stage.SetDefaultPrim(root.GetPrim())
        mesh = UsdGeom.Mesh.Define(stage, f"/Animation/{name}")
        mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(faces), 3, dtype=np.int32)))
        mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(faces.ravel()))
        mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
        mesh.CreateOrientationAttr(UsdGeom.Tokens.rightHanded)
        points, ext = mesh.CreatePointsAttr(), mesh.CreateExtentAttr()
        primvars = UsdGeom.PrimvarsAPI(mesh)
        nrm = primvars.CreatePrimvar("normals", Sdf.ValueTypeNames.Normal3fArray, UsdGeom.Tokens.faceVarying)
        nrm.SetIndices(Vt.IntArray.FromNumpy(corners.F.ravel().astype(np.int32)))
        points.Set(Vt.Vec3fArray.FromNumpy(base.astype(np.float32)))
        ext.Set(extent(base))
        nrm.Set(normals(base))
        for k, V in enumerate(frames):
            t = Usd.TimeCode(float(start_frame + k))
            points.Set(Vt.Vec3fArray.FromNumpy(V.astype(np.float32)), t)
            ext.Set(extent(V), t)
            nrm.Set(normals(V), t)
        if asset.uv is not None:
            st = primvars.CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.faceVarying)
            st.Set(Vt.Vec2fArray.FromNumpy(asset.uv.reshape(-1, 2)[corners.corner].astype(np.float32)))
            st.SetIndices(Vt.IntArray.FromNumpy(corners.F.ravel().astype(np.int32)))
        if asset.material is not None:
            _usd_material(stage, mesh, asset.material, _write_texture(path.parent, asset.material) if asset.uv is not None else None)
        stage.GetRootLayer().Save()
        del stage


def _usd_material(stage, mesh, material: Material, texture: str | None) -> None:
    """A ``UsdPreviewSurface`` material at ``/Animation/Looks/<name>`` bound to ``mesh``; diffuse from ``texture`` (a file beside the stage) or the base colour."""
    from pxr import Gf, Sdf, UsdShade

    ident = re.sub(r"\W", "_", material.name) or "material"
    if ident[0].isdigit():
        ident = "m_" + ident
    mat = UsdShade.Material.Define(stage, f"/Animation/Looks/{ident}")
    surface = UsdShade.Shader.Define(stage, mat.GetPath().AppendChild("surface"))
    surface.CreateIdAttr("UsdPreviewSurface")
    r, g, b, alpha = (float(c) for c in material.base_color)
    surface.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(0.7)
    surface.CreateInput("metallic", Sdf.ValueTypeNames.Float).Set(0.0)
    surface.CreateInput("opacity", Sdf.ValueTypeNames.Float).Set(alpha)
    diffuse = surface.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f)
    if texture:
        reader = UsdShade.Shader.Define(stage, mat.GetPath().AppendChild("st"))
        reader.CreateIdAttr("UsdPrimvarReader_float2")
        reader.CreateInput("varname", Sdf.ValueTypeNames.String).Set("st")
        tex = UsdShade.Shader.Define(stage, mat.GetPath().AppendChild("texture"))
        tex.CreateIdAttr("UsdUVTexture")
        tex.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(Sdf.AssetPath(f"./{texture}"))
        tex.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set("sRGB")
        tex.CreateInput("scale", Sdf.ValueTypeNames.Float4).Set(Gf.Vec4f(r, g, b, 1.0))
        tex.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(reader.ConnectableAPI(), "result")
        diffuse.ConnectToSource(tex.ConnectableAPI(), "rgb")
    else:
        diffuse.Set(Gf.Vec3f(r, g, b))
    mat.CreateSurfaceOutput().ConnectToSource(surface.ConnectableAPI(), "surface")
    UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(mat)


def _check_up_axis(up_axis: str) -> str:
    up = str(up_axis).upper()
    if up not in UP_AXES:
        raise ValueError(f"up_axis {up_axis!r} is not supported; use one of {list(UP_AXES)}")
    return up


def to_gltf_space(V: np.ndarray, up_axis: str = "Y", meters_per_unit: float = 1.0) -> np.ndarray:
    """Convert positions or displacements to glTF's +Y up, metres.

    Parameters
    ----------
    V : (..., 3) float
    up_axis : {'Y', 'Z'}
        Up axis of ``V``; +Z up maps ``(x, y, z)`` to ``(x, z, -y)``.
    meters_per_unit : float

    Returns
    -------
    (..., 3) float64

    Examples
    --------
    >>> to_gltf_space([[1.0, 2.0, 3.0]], up_axis="Z", meters_per_unit=0.01)
    array([[ 0.01,  0.03, -0.02]])
    """
    V = np.asarray(V, dtype=np.float64) * float(meters_per_unit)
    if _check_up_axis(up_axis) == "Z":
        V = np.stack([V[..., 0], V[..., 2], -V[..., 1]], axis=-1)
    return V


def morph_basis(rest: np.ndarray, frames: np.ndarray, components: int, rms_tolerance: float | None = None) -> MorphBasis:
    """Truncated SVD of the displacements ``frames - rest``.

    Parameters
    ----------
    rest : (n, 3) float
    frames : (T, n, 3) float
    components : int
        Number of basis targets K (1 <= K; at most T are used). With
        ``rms_tolerance``, the largest K allowed.
    rms_tolerance : float, optional
        Use the smallest K whose RMS vertex error is at most this (in the
        animation's units), up to ``components``. The RMS error of every K
        follows from the discarded singular values, so no K is tried out.

    Returns
    -------
    MorphBasis
        With the reconstruction's RMS and maximum vertex error.

    Raises
    ------
    ValueError
        If ``components`` < 1 or ``rms_tolerance`` < 0.

    Examples
    --------
    >>> rest = np.zeros((2, 3))
    >>> frames = np.array([[[0, 0, 1], [0, 0, 2]], [[0, 0, 2], [0, 0, 4]]], dtype=float)
    >>> b = morph_basis(rest, frames, 1)  # the frames are multiples of one displacement
    >>> b.targets.shape, b.weights.shape, b.max_error < 1e-12
    ((1, 2, 3), (2, 1), True)

    References
    ----------
    C. Eckart and G. Young, "The approximation of one matrix by another of
    lower rank", Psychometrika 1 (1936): the rank-K truncation of the SVD is
    the best rank-K approximation in the Frobenius norm, and its squared
    error is the sum of the discarded squared singular values.
    """
    frames = _check_frames(frames)
    if int(components) < 1:
        raise ValueError(f"pca components must be at least 1, got {components}")
    if rms_tolerance is not None and not rms_tolerance >= 0:
        raise ValueError(f"pca rms tolerance must be >= 0, got {rms_tolerance}")
    T, n, _ = frames.shape
    D = (frames - np.asarray(rest, dtype=np.float64)[None]).reshape(T, 3 * n)
    # left singular vectors from the T x T Gram matrix D D^T = U S^2 U^T (T << 3n: far cheaper than an SVD of D);
    # the targets U_K^T D = S_K V_K^T make the reconstruction the orthogonal projection of D onto span(U_K).
    # einsum, not BLAS: OpenBLAS's threads took 0.5-2 s for this 48 x 25K product on the loaded 2-core machine
    # (6 ms single-threaded), einsum's own loop 0.06-0.15 s either way.
    evals, U = np.linalg.eigh(np.einsum("ik,jk->ij", D, D))
    order = np.argsort(evals)[::-1]
    evals, U = np.clip(evals[order], 0, None), U[:, order]
    K = min(int(components), T)
    if rms_tolerance is not None:
        # squared RMS error of rank k: (sum of the eigenvalues after the k-th) / (T n), for k = 1..T
        tail = (np.sum(evals) - np.cumsum(evals)) / (T * n)
        K = min(K, int(np.argmax(tail <= rms_tolerance**2 * (1 + 1e-12))) + 1)
    weights = U[:, :K]
    targets = (weights.T @ D).reshape(K, n, 3)
    err = np.linalg.norm((weights @ targets.reshape(K, -1) - D).reshape(T, n, 3), axis=2)
    return MorphBasis(targets, weights, float(np.sqrt(np.mean(err**2))), float(err.max()))


class _GlbBuffer:
    """The binary chunk of a glb being written: buffer views and accessors appended to one blob."""

    def __init__(self, g):
        self.g, self.blob, self.views, self.accessors = g, bytearray(), [], []

    def view(self, raw: bytes, target: int | None = None) -> int:
        """Append ``raw`` (4-byte aligned) as a buffer view; its index."""
        self._pad()
        self.views.append(self.g.BufferView(buffer=0, byteOffset=len(self.blob), byteLength=len(raw), target=target))
        self.blob.extend(raw)
        return len(self.views) - 1

    def add(self, data: np.ndarray, kind: str, target: int | None = None, with_bounds: bool = False) -> int:
        """Append ``data`` as a buffer view and its accessor of type ``kind`` (with min and max when asked); the accessor's index."""
        g = self.g
        v = self.view(np.ascontiguousarray(data).tobytes(), target)
        ctype = {np.dtype(np.float32): g.FLOAT, np.dtype(np.uint16): g.UNSIGNED_SHORT, np.dtype(np.uint32): g.UNSIGNED_INT}[data.dtype]
        acc = g.Accessor(bufferView=v, componentType=ctype, count=len(data), type=kind)
        if with_bounds:
            lo, hi = (data.min(axis=0), data.max(axis=0)) if data.ndim > 1 else (data.min(keepdims=True), data.max(keepdims=True))
            acc.min, acc.max = [float(x) for x in np.atleast_1d(lo)], [float(x) for x in np.atleast_1d(hi)]
        self.accessors.append(acc)
        return len(self.accessors) - 1

    def _pad(self) -> None:
        while len(self.blob) % 4:
            self.blob.append(0)

    def padded(self) -> bytes:
        """The blob padded to a multiple of 4 bytes."""
        self._pad()
        return bytes(self.blob)


def _gltf_document(g, primitive, K: int, extras: dict, material_parts: tuple, animation: tuple, buf: _GlbBuffer):
    """The glTF document of :func:`write_glb`: one node and mesh of ``primitive`` with ``K`` morph targets, played by one weights animation.

    ``material_parts`` is (material, images, textures, samplers), ``animation``
    the accessors of (times, weights); ``buf`` holds the binary chunk.
    """
    material, images, textures, samplers = material_parts
    times, values = animation
    gltf = g.GLTF2(
        asset=g.Asset(version="2.0", generator="transplant.export"),
        scene=0,
        scenes=[g.Scene(nodes=[0])],
        nodes=[g.Node(mesh=0, name="animation")],
        meshes=[
            g.Mesh(
                name="animation",
                primitives=[primitive],
                weights=[0.0] * K,
                extras=extras,
            )
        ],
        materials=[material],
        images=images,
        textures=textures,
        samplers=samplers,
        animations=[
            g.Animation(
                name="play",
                samplers=[g.AnimationSampler(input=times, output=values, interpolation="LINEAR")],
                channels=[g.AnimationChannel(sampler=0, target=g.AnimationChannelTarget(node=0, path="weights"))],
            )
        ],
        accessors=buf.accessors,
        bufferViews=buf.views,
        buffers=[g.Buffer(byteLength=0)],
    )
    blob = buf.padded()
    gltf.buffers[0].byteLength = len(blob)
    gltf.set_binary_blob(blob)
    return gltf


def _morph_targets(rest, frames, basis, names, vmap, cmap, normals_of, rest_normals):
    """:func:`write_glb`'s morph targets (K, c, 3), weights (T, K), normal offsets (K, c, 3) or None, and target names.

    One target per frame (weights the identity) without ``basis``; the
    basis displacements, its weights and the names ``basis_k`` with it (the
    frames' normal offsets then projected on the weights).
    """
    normal_deltas = None
    if frames is not None:
        normal_deltas = np.stack([normals_of(V).reshape(-1, 3)[cmap] - rest_normals for V in frames])
    if basis is None:
        return (frames - rest[None])[:, vmap], np.eye(len(frames)), normal_deltas, names
    targets, weights = basis.targets[:, vmap], basis.weights
    names = [f"basis_{k}" for k in range(len(targets))]
    if normal_deltas is not None:  # least squares on the (orthonormal) weights
        normal_deltas = np.einsum("tk,tni->kni", weights, normal_deltas)
    return targets, weights, normal_deltas, names


def _gltf_material(g, asset: Asset, view):
    """The glTF material of ``asset`` (a plain grey one without) and its images, textures and samplers.

    ``g`` is the pygltflib module; ``view(raw)`` stores the texture's bytes
    as a buffer view of the binary and returns its index.
    """
    material = g.Material(name="default", doubleSided=True, pbrMetallicRoughness=g.PbrMetallicRoughness(
        baseColorFactor=[0.78, 0.74, 0.66, 1.0], metallicFactor=0.0, roughnessFactor=0.7))
    images, textures, samplers = [], [], []
    mat = asset.material
    if mat is not None:
        pbr = g.PbrMetallicRoughness(baseColorFactor=[float(c) for c in mat.base_color], metallicFactor=0.0, roughnessFactor=0.7)
        if mat.texture is not None and asset.uv is not None:
            images.append(g.Image(bufferView=view(mat.texture), mimeType=mat.mime))
            samplers.append(g.Sampler(magFilter=g.LINEAR, minFilter=g.LINEAR_MIPMAP_LINEAR, wrapS=g.REPEAT, wrapT=g.REPEAT))
            textures.append(g.Texture(sampler=0, source=0))
            pbr.baseColorTexture = g.TextureInfo(index=0)
        material = g.Material(name=mat.name, doubleSided=True, alphaMode="BLEND" if mat.base_color[3] < 1 else "OPAQUE", pbrMetallicRoughness=pbr)
    return material, images, textures, samplers


def write_glb(
    path: str | os.PathLike,
    rest: np.ndarray,
    faces: np.ndarray | None = None,
    frames: np.ndarray | None = None,
    uv: np.ndarray | None = None,
    fps: float = 25.0,
    up_axis: str = "Y",
    meters_per_unit: float = 1.0,
    names: Sequence[str] | None = None,
    basis: MorphBasis | None = None,
    asset: Asset | None = None,
) -> None:
    """Write a glTF 2.0 binary whose morph-target weights play the animation.

    glTF keeps one position, normal and UV per vertex, so the vertices are
    the rest mesh's distinct corners (:meth:`transplant.io.asset.Asset.corners`:
    a file vertex on a UV seam or a hard edge becomes one vertex per side;
    a file with one UV and normal per vertex keeps its vertices and their
    order). Without ``basis`` there is one morph target per frame (its
    POSITION is the frame minus the rest pose, its NORMAL the frame's
    normals minus the rest normals) and the weights animation holds weight
    1 on frame ``k``'s target at time ``k / fps`` and 0 on the others, with
    linear interpolation between frames. With ``basis`` the targets are the
    basis displacements and the animation holds ``basis.weights`` (their
    normal offsets are the frames' normal offsets projected on the weights,
    when ``frames`` is given too). The material is the asset's (base colour
    factor, and its texture embedded as the base-colour texture), or a
    plain grey one.

    Parameters
    ----------
    path : path-like
        Destination ``.glb``.
    rest : (n, 3) float
        Base positions (in the units and up axis given).
    faces : (m, 3) int, optional
        Needed without ``asset``.
    frames : (T, n, 3) float, optional
        Needed without ``basis``.
    uv : (n, 2) or (m, 3, 2) float, optional
        Per-vertex or per-corner UVs, without ``asset``; written as
        TEXCOORD_0 (flipped to glTF's top-left origin).
    fps : float
    up_axis : {'Y', 'Z'}
    meters_per_unit : float
    names : sequence of str, optional
        Frame names, stored as the mesh's ``extras.targetNames`` (Blender
        and three.js name the shape keys after them). With ``basis`` the
        targets are named ``basis_0``, ``basis_1``, ...
    basis : MorphBasis, optional
    asset : transplant.io.asset.Asset, optional
        The rest mesh with its corners, normals and material; gives the
        faces and UVs (``faces`` and ``uv`` are then ignored).

    Raises
    ------
    ValueError
        If neither ``frames`` nor ``basis`` is given.

    References
    ----------
    Khronos glTF 2.0 specification, sections 3.7.2.2 (morph targets), 3.9
    (materials) and 3.11 (animations).
    """
    import pygltflib as g

    rest = np.asarray(rest, dtype=np.float64)
    if basis is None and frames is None:
        raise ValueError("write_glb needs frames or a morph basis")
    if frames is not None:
        frames = _check_frames(frames)
    if asset is None:
        asset = asset_of_arrays(rest, faces, uv)
    corners = asset.corners()
    vmap, cmap = corners.vertex, corners.corner
    normals_of = asset.normals_of_frames()
    rest_normals = normals_of(rest).reshape(-1, 3)[cmap]
    targets, weights, normal_deltas, names = _morph_targets(rest, frames, basis, names, vmap, cmap, normals_of, rest_normals)
    T = len(weights)
    base = to_gltf_space(rest[vmap], up_axis, meters_per_unit).astype(np.float32)
    targets = to_gltf_space(targets, up_axis, meters_per_unit).astype(np.float32)
    index_type = np.uint16 if len(vmap) < 65535 else np.uint32

    buf = _GlbBuffer(g)
    view, add = buf.view, buf.add

    def turn(N: np.ndarray) -> np.ndarray:  # directions: the up-axis turn only
        return to_gltf_space(N, up_axis, 1.0).astype(np.float32)

    attrs = g.Attributes(POSITION=add(base, g.VEC3, g.ARRAY_BUFFER, True))
    attrs.NORMAL = add(turn(rest_normals), g.VEC3, g.ARRAY_BUFFER)
    if asset.uv is not None:
        uvf = asset.uv.reshape(-1, 2)[cmap].copy()
        uvf[:, 1] = 1.0 - uvf[:, 1]
        attrs.TEXCOORD_0 = add(uvf.astype(np.float32), g.VEC2, g.ARRAY_BUFFER)
    indices = add(corners.F.astype(index_type).ravel(), g.SCALAR, g.ELEMENT_ARRAY_BUFFER)
    morphs = []
    for k, t in enumerate(targets):
        m = g.Attributes(POSITION=add(t, g.VEC3, g.ARRAY_BUFFER, True))
        if normal_deltas is not None:
            m.NORMAL = add(turn(normal_deltas[k]), g.VEC3, g.ARRAY_BUFFER)
        morphs.append(m)
    times = add((np.arange(T) / float(fps)).astype(np.float32), g.SCALAR, None, True)
    values = add(np.asarray(weights, dtype=np.float32).ravel(), g.SCALAR)

    material, images, textures, samplers = _gltf_material(g, asset, view)

    primitive = g.Primitive(attributes=attrs, indices=indices, targets=morphs, mode=g.TRIANGLES, material=0)
    extras = {"targetNames": [str(s) for s in names]} if names is not None else {}
    gltf = _gltf_document(g, primitive, len(targets), extras, (material, images, textures, samplers), (times, values), buf)
    with atomic_path(path) as tmp:
        gltf.save_binary(tmp)


# --------------------------------------------------------------------------- entry


def _check_formats(formats: Sequence[str]) -> tuple:
    formats = tuple(formats)
    bad = [f for f in formats if f not in FILENAMES]
    if bad or not formats:
        raise ValueError(f"unknown export format(s) {bad or formats}; choose from {list(FORMATS)}")
    return formats


@takes_settings(ExportSettings)
def export_animation(
    rest_mesh_path: str | os.PathLike,
    frame_paths: Sequence[str | os.PathLike],
    out_dir: str | os.PathLike,
    *,
    settings: ExportSettings | None = None,
) -> ExportResult:
    """Write a mesh animation in the chosen formats into ``out_dir``.

    Parameters
    ----------
    rest_mesh_path : path-like
        The rest mesh: the target mesh for transplanted frames, the template
        for the reconstructed source.
    frame_paths : sequence of path-like
        The frame meshes, in playing order.
    out_dir : path-like
        Directory of the files (names in :data:`FILENAMES`).
    settings : transplant.settings.ExportSettings, optional
        Every option of the export (default ``ExportSettings()``), its
        fields:

        fps : float
            Frames per second (> 0).
        up_axis : {'Y', 'Z'}
            The data's up axis.
        meters_per_unit : float
            Size of one unit in metres (> 0).
        formats : sequence of {'obj', 'pc2', 'mdd', 'usd', 'glb', 'glb-pca', 'abc'}
            ``abc`` runs Blender (:func:`transplant.export.alembic.write_abc`).
        start_frame : float
            Frame number of the first frame in PC2 and USD. With 0, frame k of
            every format plays at Blender's scene frame k (Mesh Cache frame
            start 0, USD time code k, glTF time k / fps).
        pca_components : int
            Basis size K of ``glb-pca`` (the largest, with a tolerance).
        pca_rms_tolerance : float, optional
            Make ``glb-pca``'s K the smallest whose RMS vertex error is at most
            this fraction of the rest mesh's bounding-box diagonal.

    Returns
    -------
    ExportResult

    Raises
    ------
    ValueError
        Bad settings, an unknown format, or frames that do not fit the rest
        mesh (the message names the file).
    """
    formats = _check_formats(settings.formats)
    up_axis = _check_up_axis(settings.up_axis)
    fps, meters_per_unit, start_frame = settings.fps, settings.meters_per_unit, settings.start_frame
    pca_components, pca_rms_tolerance = settings.pca_components, settings.pca_rms_tolerance
    anim = load_animation(rest_mesh_path, frame_paths)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rest_V, F = anim.rest.V, anim.rest.F
    files, sizes, seconds, basis = {}, {}, {}, None
    for fmt in formats:
        t = time.perf_counter()
        p = out / FILENAMES[fmt]
        if fmt == "obj":
            write_rest_obj(p, anim.rest)
        elif fmt == "pc2":
            write_pc2(p, anim.frames, start_frame=start_frame)
        elif fmt == "mdd":
            write_mdd(p, anim.frames, fps=fps)
        elif fmt == "usd":
            write_usd(p, anim.frames, fps=fps, start_frame=start_frame, up_axis=up_axis, meters_per_unit=meters_per_unit,
                      rest=rest_V, asset=anim.rest)
        elif fmt == "glb":
            write_glb(p, rest_V, frames=anim.frames, fps=fps, up_axis=up_axis, meters_per_unit=meters_per_unit, names=anim.names,
                      asset=anim.rest)
        elif fmt == "abc":
            from .alembic import write_abc

            write_abc(p, anim.rest, anim.frames, fps=fps, start_frame=round(start_frame), up_axis=up_axis)
        else:
            tol = None if pca_rms_tolerance is None else pca_rms_tolerance * float(np.linalg.norm(np.ptp(rest_V, axis=0)))
            basis = morph_basis(rest_V, anim.frames, pca_components, tol)
            write_glb(p, rest_V, frames=anim.frames, fps=fps, up_axis=up_axis, meters_per_unit=meters_per_unit, basis=basis,
                      asset=anim.rest)
        files[fmt], sizes[fmt], seconds[fmt] = str(p), p.stat().st_size, time.perf_counter() - t
        log.info("wrote %s (%.2f MB) in %.2f s", p, sizes[fmt] / 1e6, seconds[fmt])
    summary = {
        "frames": len(anim.frames),
        "vertices": len(rest_V),
        "faces": len(F),
        "fps": fps,
        "files": {f: {"path": Path(files[f]).name, "bytes": sizes[f], "seconds": round(seconds[f], 4)} for f in files},
    }
    if basis is not None:
        diag = float(np.linalg.norm(np.ptp(rest_V, axis=0)))
        summary["pca"] = {
            "components": len(basis.targets),
            "rms_error": basis.rms_error,
            "max_error": basis.max_error,
            "rms_error_of_diagonal": basis.rms_error / diag,
            "max_error_of_diagonal": basis.max_error / diag,
        }
        log.info(
            "glb-pca: %d targets, reconstruction rms %.3g (%.4f%% of the diagonal), max %.3g (%.4f%%)",
            len(basis.targets), basis.rms_error, 100 * basis.rms_error / diag, basis.max_error, 100 * basis.max_error / diag,
        )
    with atomic_path(out / "export.json") as tmp:
        Path(tmp).write_text(json.dumps(summary, indent=2))
    return ExportResult(files, sizes, seconds, basis)
