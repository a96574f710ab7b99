"""Animation files for other programs: OBJ rest pose, PC2, MDD, USD and glTF.

A mesh animation here is a rest mesh (its faces, vertex order, UVs and
normals) plus ``T`` frames of vertex positions in that vertex order: the
transplanted target (``results/{dataset}/transplant/{frame}.ply`` over the
target mesh) or the reconstructed source (``track/{frame}.ply`` over the
template). :func:`export_animation` writes it as

- ``obj``, ``rest.obj``: the rest mesh, read by every DCC; the base the two
  point caches drive;
- ``pc2``, ``animation.pc2``: Blender / 3ds Max point cache (Blender's Mesh
  Cache modifier);
- ``mdd``, ``animation.mdd``: LightWave / Blender MDD (Mesh Cache modifier);
- ``usd``, ``animation.usdc``: USD, a ``UsdGeom.Mesh`` with time-sampled
  points;
- ``glb``, ``animation.glb``: glTF 2.0 binary, one morph target per frame and
  an animation of the weights;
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

Run as a module::

    python -m transplant.export --rest target.ply --frames t/000.ply t/001.ply ... --out-dir export/target
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import struct
import time
from pathlib import Path
from typing import NamedTuple, Sequence

import numpy as np

from .io import atomic_path, load_trimesh, read_mesh
from .progress import Progress
from .settings import ExportSettings, takes_settings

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
    "main",
]

FILENAMES = {
    "obj": "rest.obj",
    "pc2": "animation.pc2",
    "mdd": "animation.mdd",
    "usd": "animation.usdc",
    "glb": "animation.glb",
    "glb-pca": "animation-pca.glb",
}
FORMATS = tuple(FILENAMES)
DEFAULT_FORMATS = ("obj", "pc2", "mdd", "usd", "glb")
UP_AXES = ("Y", "Z")


class Animation(NamedTuple):
    """A mesh animation over one rest mesh.

    Attributes
    ----------
    rest : trimesh.Trimesh
        The rest mesh as loaded by :func:`transplant.io.load_trimesh`
        (vertex order, UVs and normals of its file).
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
        The rest mesh (PLY, OBJ, OFF); its attributes are kept.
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
    if len(frame_paths) == 0:
        raise ValueError(f"no frame files given for rest mesh {rest_mesh_path}; pass at least one frame mesh")
    rest = load_trimesh(rest_mesh_path)
    F = np.asarray(rest.faces)
    n = len(rest.vertices)
    frames = np.empty((len(frame_paths), n, 3))
    progress = Progress(len(frame_paths), "export: read frame")
    for i, p in enumerate(frame_paths):
        m = read_mesh(p)
        if len(m.V) != n:
            raise ValueError(
                f"frame {p} has {len(m.V)} vertices but the rest mesh {rest_mesh_path} has {n}; "
                "export frames together with the mesh they were computed for (the target for transplant/, the template for track/)"
            )
        if m.F.shape != F.shape or not np.array_equal(m.F, F):
            raise ValueError(f"frame {p} has other faces than the rest mesh {rest_mesh_path}; the frames must share its connectivity")
        frames[i] = m.V
        progress.step(Path(p).stem)
    return Animation(rest, frames, [Path(p).stem for p in frame_paths])


def _uv(rest) -> np.ndarray | None:
    """Per-vertex UVs of a trimesh, or None."""
    uv = getattr(rest.visual, "uv", None)
    if uv is None:
        return None
    uv = np.asarray(uv, dtype=np.float64)
    return uv if uv.shape == (len(rest.vertices), 2) else None


def _check_frames(frames: np.ndarray) -> np.ndarray:
    frames = np.asarray(frames, dtype=np.float64)
    if frames.ndim != 3 or frames.shape[2] != 3 or len(frames) == 0:
        raise ValueError(f"frames has shape {frames.shape}; expected (T, n, 3) with T >= 1")
    if not np.isfinite(frames).all():
        raise ValueError("frames contain NaN or infinite coordinates; check the frame meshes")
    return frames


# --------------------------------------------------------------------------- writers


def write_rest_obj(path: str | os.PathLike, rest) -> None:
    """Write the rest mesh as OBJ with its vertex order, UVs and vertex normals.

    Parameters
    ----------
    path : path-like
        Destination ``.obj``; a material with a texture goes beside it.
    rest : trimesh.Trimesh
        As loaded by :func:`transplant.io.load_trimesh`. Normals read from
        its file are written as they are; otherwise area-weighted vertex
        normals are computed.
    """
    import trimesh

    path = Path(path)
    text, extra = trimesh.exchange.obj.export_obj(
        rest, include_normals=True, include_texture=_uv(rest) is not None, return_texture=True, mtl_name=f"{path.stem}.mtl"
    )
    for name, data in extra.items():
        with atomic_path(path.parent / name) as tmp:
            Path(tmp).write_bytes(data)
    with atomic_path(path) as tmp:
        Path(tmp).write_text(text)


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
    faces: np.ndarray,
    uv: np.ndarray | None = None,
    fps: float = 25.0,
    start_frame: float = 0.0,
    up_axis: str = "Y",
    meters_per_unit: float = 1.0,
    name: str = "mesh",
    rest: np.ndarray | None = None,
) -> None:
    """Write a USD crate file with one ``UsdGeom.Mesh`` whose points are time-sampled.

    The stage has ``/Animation`` (an Xform, the default prim) holding the
    mesh ``/Animation/<name>``: triangle topology, ``subdivisionScheme =
    none``, ``points`` and ``extent`` sampled at time codes
    ``start_frame + k``, UVs as the ``primvars:st`` primvar (vertex
    interpolation). The stage's ``timeCodesPerSecond`` and
    ``framesPerSecond`` are ``fps``, its start and end time codes span the
    frames, and ``upAxis`` and ``metersPerUnit`` are set.

    Parameters
    ----------
    path : path-like
        Destination, ``.usdc`` (crate) or ``.usda`` (text).
    frames : (T, n, 3) float
    faces : (m, 3) int
    uv : (n, 2) float, optional
    fps : float
    start_frame : float
        Time code of the first frame.
    up_axis : {'Y', 'Z'}
    meters_per_unit : float
    name : str
        Name of the mesh prim (a valid USD identifier).
    rest : (n, 3) float, optional
        Default (untimed) value of ``points``; the first frame if omitted.
    """
    from pxr import Gf, Sdf, Usd, UsdGeom, Vt

    frames = _check_frames(frames)
    up_axis = _check_up_axis(up_axis)
    faces = np.asarray(faces, dtype=np.int32)
    path = Path(path)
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
        points, extent = mesh.CreatePointsAttr(), mesh.CreateExtentAttr()
        base = frames[0] if rest is None else np.asarray(rest, dtype=np.float64)
        points.Set(Vt.Vec3fArray.FromNumpy(base.astype(np.float32)))
        extent.Set(Vt.Vec3fArray([Gf.Vec3f(*map(float, base.min(0))), Gf.Vec3f(*map(float, base.max(0)))]))
        for k, V in enumerate(frames):
            t = Usd.TimeCode(float(start_frame + k))
            points.Set(Vt.Vec3fArray.FromNumpy(V.astype(np.float32)), t)
            extent.Set(Vt.Vec3fArray([Gf.Vec3f(*map(float, V.min(0))), Gf.Vec3f(*map(float, V.max(0)))]), t)
        if uv is not None:
            st = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.vertex)
            st.Set(Vt.Vec2fArray.FromNumpy(np.asarray(uv, dtype=np.float32)))
        stage.GetRootLayer().Save()
        del stage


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


def write_glb(
    path: str | os.PathLike,
    rest: np.ndarray,
    faces: np.ndarray,
    frames: np.ndarray | None = None,
    uv: np.ndarray | None = None,
    fps: float = 25.0,
    up_axis: str = "Y",
    meters_per_unit: float = 1.0,
    names: Sequence[str] | None = None,
    basis: MorphBasis | None = None,
) -> None:
    """Write a glTF 2.0 binary whose morph-target weights play the animation.

    Without ``basis`` there is one morph target per frame (its POSITION is
    the frame minus the rest pose) and the weights animation holds weight 1
    on frame ``k``'s target at time ``k / fps`` and 0 on the others, with
    linear interpolation between frames. With ``basis`` the targets are the
    basis displacements and the animation holds ``basis.weights``.

    Parameters
    ----------
    path : path-like
        Destination ``.glb``.
    rest : (n, 3) float
        Base positions (in the units and up axis given).
    faces : (m, 3) int
    frames : (T, n, 3) float, optional
        Needed without ``basis``.
    uv : (n, 2) float, optional
        Written as TEXCOORD_0 (flipped to glTF's top-left origin).
    fps : float
    up_axis : {'Y', 'Z'}
    meters_per_unit : float
    names : sequence of str, optional
        Frame names, stored as the mesh's ``extras.targetNames`` (Blender
        and three.js name the shape keys after them). With ``basis`` the
        targets are named ``basis_0``, ``basis_1``, ...
    basis : MorphBasis, optional

    Raises
    ------
    ValueError
        If neither ``frames`` nor ``basis`` is given.

    References
    ----------
    Khronos glTF 2.0 specification, sections 3.7.2.2 (morph targets) and
    3.11 (animations).
    """
    import pygltflib as g

    rest = np.asarray(rest, dtype=np.float64)
    if basis is None:
        if frames is None:
            raise ValueError("write_glb needs frames or a morph basis")
        frames = _check_frames(frames)
        targets = frames - rest[None]
        T = len(frames)
        weights = np.eye(T)
    else:
        targets, weights = basis.targets, basis.weights
        T = len(weights)
        names = [f"basis_{k}" for k in range(len(targets))]
    base = to_gltf_space(rest, up_axis, meters_per_unit).astype(np.float32)
    targets = to_gltf_space(targets, up_axis, meters_per_unit).astype(np.float32)
    faces = np.asarray(faces)
    index_type = np.uint16 if len(rest) < 65535 else np.uint32

    blob = bytearray()
    views: list = []
    accessors: list = []

    def add(data: np.ndarray, kind: str, target: int | None = None, with_bounds: bool = False) -> int:
        while len(blob) % 4:
            blob.append(0)
        raw = np.ascontiguousarray(data).tobytes()
        views.append(g.BufferView(buffer=0, byteOffset=len(blob), byteLength=len(raw), target=target))
        blob.extend(raw)
        ctype = {np.dtype(np.float32): g.FLOAT, np.dtype(np.uint16): g.UNSIGNED_SHORT, np.dtype(np.uint32): g.UNSIGNED_INT}[data.dtype]
        acc = g.Accessor(bufferView=len(views) - 1, componentType=ctype, count=len(data), type=kind)
        if with_bounds:
            lo, hi = (data.min(axis=0), data.max(axis=0)) if data.ndim > 1 else (data.min(keepdims=True), data.max(keepdims=True))
            acc.min, acc.max = [float(x) for x in np.atleast_1d(lo)], [float(x) for x in np.atleast_1d(hi)]
        accessors.append(acc)
        return len(accessors) - 1

    attrs = g.Attributes(POSITION=add(base, g.VEC3, g.ARRAY_BUFFER, True))
    if uv is not None:
        uvf = np.asarray(uv, dtype=np.float64).copy()
        uvf[:, 1] = 1.0 - uvf[:, 1]
        attrs.TEXCOORD_0 = add(uvf.astype(np.float32), g.VEC2, g.ARRAY_BUFFER)
    indices = add(faces.astype(index_type).ravel(), g.SCALAR, g.ELEMENT_ARRAY_BUFFER)
    morphs = [g.Attributes(POSITION=add(t, g.VEC3, g.ARRAY_BUFFER, True)) for t in targets]
    times = add((np.arange(T) / float(fps)).astype(np.float32), g.SCALAR, None, True)
    values = add(np.asarray(weights, dtype=np.float32).ravel(), g.SCALAR)

    K = len(targets)
    extras = {"targetNames": [str(s) for s in names]} if names is not None else {}
    gltf = g.GLTF2(
        asset=g.Asset(version="2.0", generator="transplant.export"),
        scene=0,
        scenes=[g.Scene(nodes=[0])],
        nodes=[g.Node(mesh=0, name="animation")],
        meshes=[
            g.Mesh(
                name="animation",
                primitives=[g.Primitive(attributes=attrs, indices=indices, targets=morphs, mode=g.TRIANGLES, material=0)],
                weights=[0.0] * K,
                extras=extras,
            )
        ],
        materials=[g.Material(name="default", doubleSided=True, pbrMetallicRoughness=g.PbrMetallicRoughness(baseColorFactor=[0.78, 0.74, 0.66, 1.0], metallicFactor=0.0, roughnessFactor=0.7))],
        animations=[
            g.Animation(
                name="play",
                samplers=[g.AnimationSampler(input=times, output=values, interpolation="LINEAR")],
                channels=[g.AnimationChannel(sampler=0, target=g.AnimationChannelTarget(node=0, path="weights"))],
            )
        ],
        accessors=accessors,
        bufferViews=views,
        buffers=[g.Buffer(byteLength=0)],
    )
    while len(blob) % 4:
        blob.append(0)
    gltf.buffers[0].byteLength = len(blob)
    gltf.set_binary_blob(bytes(blob))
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
    fps: float = 25.0,
    up_axis: str = "Y",
    meters_per_unit: float = 1.0,
    formats: Sequence[str] = DEFAULT_FORMATS,
    start_frame: float = 0.0,
    pca_components: int = 16,
    pca_rms_tolerance: float | None = None,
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
    fps : float
        Frames per second (> 0).
    up_axis : {'Y', 'Z'}
        The data's up axis.
    meters_per_unit : float
        Size of one unit in metres (> 0).
    formats : sequence of {'obj', 'pc2', 'mdd', 'usd', 'glb', 'glb-pca'}
    start_frame : float
        Frame number of the first frame in PC2 and USD. With 0, frame k of
        every format plays at Blender's scene frame k (Mesh Cache frame
        start 0, USD time code k, glTF time k / fps).
    pca_components : int
        Basis size K of ``glb-pca`` (the largest, with a tolerance).
    pca_rms_tolerance : float, optional
        Make ``glb-pca``'s K the smallest whose RMS vertex error is at most
        this fraction of the rest mesh's bounding-box diagonal.
    settings : transplant.settings.ExportSettings, optional
        The stage's settings object: it gives every option above that is
        not passed as a keyword (:func:`transplant.settings.takes_settings`).

    Returns
    -------
    ExportResult

    Raises
    ------
    ValueError
        Bad settings, an unknown format, or frames that do not fit the rest
        mesh (the message names the file).
    """
    formats = _check_formats(formats)
    up_axis = _check_up_axis(up_axis)
    if not (np.isfinite(fps) and fps > 0):
        raise ValueError(f"fps must be a positive number, got {fps!r}")
    if not (np.isfinite(meters_per_unit) and meters_per_unit > 0):
        raise ValueError(f"meters_per_unit must be a positive number, got {meters_per_unit!r}")
    anim = load_animation(rest_mesh_path, frame_paths)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rest_V, F, uv = np.asarray(anim.rest.vertices, dtype=np.float64), np.asarray(anim.rest.faces), _uv(anim.rest)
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
            write_usd(p, anim.frames, F, uv, fps, start_frame, up_axis, meters_per_unit, rest=rest_V)
        elif fmt == "glb":
            write_glb(p, rest_V, F, anim.frames, uv, fps, up_axis, meters_per_unit, names=anim.names)
        else:
            tol = None if pca_rms_tolerance is None else pca_rms_tolerance * float(np.linalg.norm(np.ptp(rest_V, axis=0)))
            basis = morph_basis(rest_V, anim.frames, pca_components, tol)
            write_glb(p, rest_V, F, None, uv, fps, up_axis, meters_per_unit, basis=basis)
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


def build_parser(prog: str = "python -m transplant.export") -> argparse.ArgumentParser:
    """The module CLI's parser (named ``prog``); the options' defaults are :class:`transplant.settings.ExportSettings`'s."""
    from ._modcli import add_common_arguments

    d = ExportSettings()
    ap = argparse.ArgumentParser(prog=prog, description="Write a mesh animation as OBJ + PC2/MDD, USD and glTF.")
    ap.add_argument("--rest", required=True, help="rest mesh (the target, or the template for the source)")
    ap.add_argument("--frames", nargs="+", action="extend", required=True, help="frame meshes in playing order (or --frames=FILE once a frame)")
    ap.add_argument("--out-dir", required=True, help="directory of the exported files")
    ap.add_argument("--fps", type=float, default=d.fps, help=f"frames per second (default {d.fps:g})")
    ap.add_argument("--up-axis", default=d.up_axis, choices=UP_AXES, help=f"the data's up axis (default {d.up_axis})")
    ap.add_argument("--meters-per-unit", type=float, default=d.meters_per_unit, help=f"metres per unit (default {d.meters_per_unit:g})")
    ap.add_argument("--start-frame", type=float, default=d.start_frame, help=f"frame number of the first frame in PC2/USD (default {d.start_frame:g})")
    ap.add_argument("--formats", nargs="+", default=list(d.formats), help=f"any of {', '.join(FORMATS)} (default: {' '.join(d.formats)})")
    ap.add_argument("--pca-components", type=int, default=d.pca_components,
                    help=f"basis size of glb-pca (default {d.pca_components}; the largest with --pca-rms-tolerance)")
    ap.add_argument("--pca-rms-tolerance", type=float, default=d.pca_rms_tolerance,
                    help="glb-pca: smallest basis whose RMS error is at most this fraction of the diagonal")
    add_common_arguments(ap)
    return ap


def settings_of(args: argparse.Namespace) -> ExportSettings:
    """The :class:`~transplant.settings.ExportSettings` the module CLI's options give (validated there)."""
    from .settings import for_stage

    return for_stage("export", {
        "fps": args.fps, "up_axis": args.up_axis, "meters_per_unit": args.meters_per_unit, "formats": list(args.formats),
        "start_frame": args.start_frame, "pca_components": args.pca_components, "pca_rms_tolerance": args.pca_rms_tolerance,
    })


def _run(args) -> None:
    export_animation(args.rest, args.frames, args.out_dir, settings=settings_of(args))


def main(argv: list[str] | None = None, prog: str = "python -m transplant.export") -> int:
    """Module CLI: ``python -m transplant.export --rest R --frames F1 F2 ... --out-dir D``
    (also the console command ``transplant export``, with ``prog`` its name)."""
    from ._modcli import run

    return run("export", build_parser(prog), _run, argv)


if __name__ == "__main__":
    raise SystemExit(main())
