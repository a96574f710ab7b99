"""Exports (transplant.export.animation) read back by independent readers and real clients.

PC2 and MDD are parsed with ``struct`` from their format descriptions, USD
is reopened with ``pxr.Usd``, the glb is parsed from its chunks (not with
pygltflib, which wrote it) and run through the Khronos glTF validator, and
Blender imports all of them. Tolerances are float32 rounding: the files
store float32, the frames float64.
"""

from __future__ import annotations

import json
import os
import shutil
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from transplant.export import animation as export
from transplant.io.asset import read_obj
from transplant.io.meshio import read_mesh, write_mesh
from transplant.settings import ExportSettings

ROOT = Path(__file__).resolve().parents[1]
NODE_MODULES = ROOT / ".tools" / "node_modules"
FPS = 25


def _uv_sphere_obj(path: Path):
    """A 162-vertex icosphere with spherical UVs, written as OBJ with vt."""
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=2)
    V = np.asarray(m.vertices)
    uv = np.column_stack([0.5 + np.arctan2(V[:, 1], V[:, 0]) / (2 * np.pi), 0.5 + np.arcsin(np.clip(V[:, 2], -1, 1)) / np.pi])
    tm = trimesh.Trimesh(V, m.faces, visual=trimesh.visual.TextureVisuals(uv=uv), process=False)
    text = trimesh.exchange.obj.export_obj(tm, include_normals=True, include_texture=True, mtl_name="rest_in.mtl")
    path.write_text(text if isinstance(text, str) else text[0])
    return V, np.asarray(m.faces), uv


def _animate(V: np.ndarray, T: int) -> np.ndarray:
    """A twist about z growing over the frames, a bend and a translation: non-rigid motion."""
    out = []
    for t in range(T):
        a = 0.6 * t / max(T - 1, 1) * V[:, 2]
        c, s = np.cos(a), np.sin(a)
        W = np.column_stack([c * V[:, 0] - s * V[:, 1], s * V[:, 0] + c * V[:, 1], V[:, 2] * (1 + 0.05 * t)])
        W[:, 0] += 0.1 * t * W[:, 2] ** 2
        out.append(W + np.array([0.02 * t, -0.01 * t, 0.03 * t]))
    return np.stack(out)


@pytest.fixture(scope="module")
def anim(tmp_path_factory):
    """Rest OBJ with UVs and normals, 6 frame PLYs, and the exports of all formats."""
    tmp_path = tmp_path_factory.mktemp("anim")
    V, F, uv = _uv_sphere_obj(tmp_path / "rest_in.obj")
    frames = _animate(V, 6)
    paths = []
    for t, W in enumerate(frames):
        p = tmp_path / "frames" / f"{t:03d}.ply"
        write_mesh(p, W, F)
        paths.append(p)
    res = export.export_animation(tmp_path / "rest_in.obj", paths, tmp_path / "out", settings=ExportSettings(fps=FPS, formats=export.FORMATS, pca_components=3))
    truth = np.stack([read_mesh(p).V for p in paths])  # what the frame files hold
    return {"dir": tmp_path / "out", "V": V, "F": F, "uv": uv, "frames": truth, "paths": paths, "result": res, "rest": tmp_path / "rest_in.obj"}


# --------------------------------------------------------------------------- independent readers


def read_pc2(path):
    """PC2 from its description: little-endian 32-byte header, then float32 xyz."""
    data = Path(path).read_bytes()
    magic, version, n, start, rate, T = struct.unpack_from("<12siiffi", data, 0)
    assert magic == b"POINTCACHE2\0" and version == 1
    assert len(data) == 32 + T * n * 12
    P = np.array(struct.unpack_from(f"<{T * n * 3}f", data, 32)).reshape(T, n, 3)
    return P, start, rate


def read_mdd(path):
    """MDD from its description: big-endian frame and vertex counts, T float32 times, float32 xyz."""
    data = Path(path).read_bytes()
    T, n = struct.unpack_from(">ii", data, 0)
    times = np.array(struct.unpack_from(f">{T}f", data, 8))
    assert len(data) == 8 + 4 * T + T * n * 12
    P = np.array(struct.unpack_from(f">{T * n * 3}f", data, 8 + 4 * T)).reshape(T, n, 3)
    return P, times


def read_glb(path):
    """Parse a glb (header, JSON chunk, BIN chunk) without pygltflib; return the JSON and an accessor reader."""
    data = Path(path).read_bytes()
    magic, version, length = struct.unpack_from("<4sII", data, 0)
    assert magic == b"glTF" and version == 2 and length == len(data)
    jlen, jtype = struct.unpack_from("<II", data, 12)
    assert jtype == 0x4E4F534A
    doc = json.loads(data[20 : 20 + jlen])
    blen, btype = struct.unpack_from("<II", data, 20 + jlen)
    assert btype == 0x004E4942
    blob = data[28 + jlen : 28 + jlen + blen]
    ncomp = {"SCALAR": 1, "VEC2": 2, "VEC3": 3}
    dtypes = {5126: "<f4", 5125: "<u4", 5123: "<u2"}

    def accessor(i):
        a = doc["accessors"][i]
        bv = doc["bufferViews"][a["bufferView"]]
        off = bv.get("byteOffset", 0) + a.get("byteOffset", 0)
        k = ncomp[a["type"]]
        arr = np.frombuffer(blob, dtype=dtypes[a["componentType"]], count=a["count"] * k, offset=off)
        return arr.reshape(a["count"], k) if k > 1 else arr

    return doc, accessor


def glb_frames(path):
    """Rebuild every key frame of the weights animation: base + sum_k w_k(t) * target_k."""
    doc, acc = read_glb(path)
    prim = doc["meshes"][0]["primitives"][0]
    base = acc(prim["attributes"]["POSITION"]).astype(np.float64)
    targets = np.stack([acc(t["POSITION"]) for t in prim["targets"]]).astype(np.float64)
    (anim,) = doc["animations"]
    sampler = anim["samplers"][anim["channels"][0]["sampler"]]
    times = acc(sampler["input"])
    W = acc(sampler["output"]).reshape(len(times), len(targets))
    return times, base[None] + np.einsum("tk,kni->tni", W, targets), doc, acc


# --------------------------------------------------------------------------- formats


def test_pc2_and_mdd_match_the_frame_files(anim):
    P, start, rate = read_pc2(anim["dir"] / "animation.pc2")
    assert (start, rate) == (0.0, 1.0)
    np.testing.assert_allclose(P, anim["frames"], atol=1e-6)  # float32 rounding of |x| < 2
    M, times = read_mdd(anim["dir"] / "animation.mdd")
    np.testing.assert_allclose(M, anim["frames"], atol=1e-6)
    np.testing.assert_allclose(times, np.arange(6) / FPS, rtol=1e-6)


def test_usd_time_samples_and_metadata(anim, tmp_path):
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.Open(str(anim["dir"] / "animation.usdc"))
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.y
    assert UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    assert stage.GetTimeCodesPerSecond() == FPS
    assert (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (0.0, 5.0)
    mesh = UsdGeom.Mesh(stage.GetDefaultPrim().GetChildren()[0])
    assert mesh.GetSubdivisionSchemeAttr().Get() == UsdGeom.Tokens.none
    np.testing.assert_array_equal(np.asarray(mesh.GetFaceVertexIndicesAttr().Get()).reshape(-1, 3), anim["F"])
    pts = mesh.GetPointsAttr()
    assert pts.GetTimeSamples() == [0.0, 1.0, 2.0, 3.0, 4.0, 5.0]
    for k, truth in enumerate(anim["frames"]):
        np.testing.assert_allclose(np.asarray(pts.Get(k)), truth, atol=1e-6)
        lo, hi = np.asarray(mesh.GetExtentAttr().Get(k))
        np.testing.assert_allclose(lo, truth.min(0), atol=1e-6)
        np.testing.assert_allclose(hi, truth.max(0), atol=1e-6)
    # UVs and normals are face-varying and indexed: one value per corner once flattened
    st = UsdGeom.PrimvarsAPI(mesh).GetPrimvar("st")
    assert st.GetInterpolation() == UsdGeom.Tokens.faceVarying and st.IsIndexed()
    np.testing.assert_allclose(np.asarray(st.ComputeFlattened()).reshape(-1, 3, 2), anim["uv"][anim["F"]], atol=1e-6)
    nrm = UsdGeom.PrimvarsAPI(mesh).GetPrimvar("normals")
    assert nrm.GetInterpolation() == UsdGeom.Tokens.faceVarying and nrm.GetAttr().GetTimeSamples() == pts.GetTimeSamples()
    np.testing.assert_allclose(np.asarray(nrm.ComputeFlattened(0)).reshape(-1, 3, 3), read_obj(anim["rest"]).normals, atol=1e-6)
    # Z up and centimetres go into the stage metadata, the points stay as they are
    export.write_usd(tmp_path / "z.usda", anim["frames"][:2], anim["F"], up_axis="Z", meters_per_unit=0.01, fps=30, start_frame=1)
    z = Usd.Stage.Open(str(tmp_path / "z.usda"))
    assert UsdGeom.GetStageUpAxis(z) == UsdGeom.Tokens.z and UsdGeom.GetStageMetersPerUnit(z) == 0.01
    assert (z.GetStartTimeCode(), z.GetEndTimeCode(), z.GetTimeCodesPerSecond()) == (1.0, 2.0, 30.0)


def _usd_validation_errors(path):
    from pxr import Usd, UsdValidation

    validators = UsdValidation.ValidationRegistry().GetOrLoadAllValidators()
    errors = UsdValidation.ValidationContext(validators).Validate(Usd.Stage.Open(str(path)))
    return [f"{e.GetName()}: {e.GetMessage()}" for e in errors]


def test_usd_passes_the_usd_validators(anim, tmp_path):
    """Every validator that usd-core registers (stage metadata, geometry, composition, ...) accepts the file."""
    assert _usd_validation_errors(anim["dir"] / "animation.usdc") == []
    # the validators do catch a stage without up axis and metres per unit
    from pxr import Usd, UsdGeom

    bare = Usd.Stage.CreateNew(str(tmp_path / "bare.usda"))
    bare.SetDefaultPrim(UsdGeom.Xform.Define(bare, "/A").GetPrim())
    bare.GetRootLayer().Save()
    names = {e.split(":")[0] for e in _usd_validation_errors(tmp_path / "bare.usda")}
    assert {"MissingUpAxisMetadata", "MissingMetersPerUnitMetadata"} <= names


def test_glb_morph_targets_rebuild_every_frame(anim):
    times, rebuilt, doc, acc = glb_frames(anim["dir"] / "animation.glb")
    np.testing.assert_allclose(times, np.arange(6) / FPS, rtol=1e-6)
    np.testing.assert_allclose(rebuilt, anim["frames"], atol=2e-6)  # float32 base + float32 offsets
    assert doc["meshes"][0]["extras"]["targetNames"] == [f"{t:03d}" for t in range(6)]
    prim = doc["meshes"][0]["primitives"][0]
    uv = acc(prim["attributes"]["TEXCOORD_0"])
    np.testing.assert_allclose(uv[:, 0], anim["uv"][:, 0], atol=1e-6)
    np.testing.assert_allclose(uv[:, 1], 1 - anim["uv"][:, 1], atol=1e-6)  # glTF's UV origin is top left
    np.testing.assert_array_equal(acc(prim["indices"]).reshape(-1, 3), anim["F"])


def test_glb_z_up_and_units_convert_to_gltf_space(anim, tmp_path):
    fr = anim["frames"]
    export.write_glb(tmp_path / "z.glb", fr[0], anim["F"], fr, up_axis="Z", meters_per_unit=0.01)
    _, rebuilt, _, _ = glb_frames(tmp_path / "z.glb")
    expected = 0.01 * np.stack([fr[..., 0], fr[..., 2], -fr[..., 1]], axis=-1)
    np.testing.assert_allclose(rebuilt, expected, atol=1e-7)


def test_glb_pca_basis_error_is_the_svd_tail(anim):
    """Eckart-Young: the rank-K reconstruction's squared error is the sum of the discarded squared singular values."""
    rest, fr = anim["V"], anim["frames"]
    D = (fr - rest).reshape(len(fr), -1)
    S = np.linalg.svd(D, compute_uv=False)
    for K in (1, 2, 3):
        b = export.morph_basis(rest, fr, K)
        assert b.targets.shape == (K, len(rest), 3) and b.weights.shape == (len(fr), K)
        np.testing.assert_allclose(b.rms_error**2 * D.size / 3, np.sum(S[K:] ** 2), rtol=1e-6)
    full = export.morph_basis(rest, fr, len(fr))
    assert full.max_error < 1e-12
    # a tolerance picks the smallest K that meets it (the RMS of rank K follows from the discarded singular values)
    rms = [export.morph_basis(rest, fr, K).rms_error for K in range(1, len(fr) + 1)]
    for tol in (rms[0] * 1.01, rms[1] * 1.01, rms[2] * 0.99):
        b = export.morph_basis(rest, fr, len(fr), rms_tolerance=tol)
        K = len(b.targets)
        assert b.rms_error <= tol and (K == 1 or rms[K - 2] > tol), (tol, K)
    assert len(export.morph_basis(rest, fr, 2, rms_tolerance=0.0).targets) == 2  # capped by components
    with pytest.raises(ValueError, match="tolerance must be >= 0"):
        export.morph_basis(rest, fr, 2, rms_tolerance=-1)
    # the written glb-pca rebuilds the frames within the basis error (+ float32 rounding)
    b = anim["result"].basis
    _, rebuilt, doc, _ = glb_frames(anim["dir"] / "animation-pca.glb")
    assert len(doc["meshes"][0]["primitives"][0]["targets"]) == 3
    err = np.linalg.norm(rebuilt - fr, axis=2)
    assert err.max() <= b.max_error + 1e-5
    assert abs(np.sqrt(np.mean(err**2)) - b.rms_error) < 1e-5


def read_obj_corners(path):
    """An OBJ of triangles from its description: v lines, and per corner the v, vt and vn it names (0-based)."""
    lines = Path(path).read_text().splitlines()
    rows = {k: np.array([list(map(float, ln.split()[1:])) for ln in lines if ln.startswith(k + " ")]) for k in ("v", "vt", "vn")}
    corners = np.array([[[int(i) - 1 for i in c.split("/")] for c in ln.split()[1:]] for ln in lines if ln.startswith("f ")])
    F = corners[..., 0]
    return rows["v"], F, rows["vt"][corners[..., 1]], rows["vn"][corners[..., 2]]


def test_rest_obj_keeps_order_uvs_and_normals(anim):
    v, F, vt, vn = read_obj_corners(anim["dir"] / "rest.obj")
    np.testing.assert_allclose(v, anim["V"], atol=1e-7)
    np.testing.assert_array_equal(F, anim["F"])
    np.testing.assert_allclose(vt, anim["uv"][anim["F"]], atol=1e-7)
    np.testing.assert_allclose(vn, read_obj(anim["rest"]).normals, atol=1e-6)  # the input file's normals


def test_export_json_records_sizes(anim):
    info = json.loads((anim["dir"] / "export.json").read_text())
    assert info["frames"] == 6 and info["vertices"] == len(anim["V"])
    for fmt, name in export.FILENAMES.items():
        assert info["files"][fmt]["bytes"] == (anim["dir"] / name).stat().st_size > 0
    diag = np.linalg.norm(np.ptp(anim["V"], axis=0))
    assert info["pca"]["components"] == 3
    assert abs(info["pca"]["max_error_of_diagonal"] - anim["result"].basis.max_error / diag) < 1e-12
    # a per-frame glb holds the base and one float32 xyz offset per vertex per frame
    assert info["files"]["glb"]["bytes"] >= 6 * len(anim["V"]) * 12


# --------------------------------------------------------------------------- errors


def test_bad_inputs_name_the_file_and_the_fix(anim, tmp_path):
    rest, paths = anim["rest"], anim["paths"]
    other = tmp_path / "other.ply"
    write_mesh(other, anim["V"][:100], np.array([[0, 1, 2]]))
    with pytest.raises(ValueError, match=r"other\.ply has 100 vertices but the rest mesh .*rest_in\.obj has 162"):
        export.export_animation(rest, [paths[0], other], tmp_path / "x")
    flipped = tmp_path / "flipped.ply"
    write_mesh(flipped, anim["V"], anim["F"][:, ::-1])
    with pytest.raises(ValueError, match=r"flipped\.ply has other faces"):
        export.export_animation(rest, [flipped], tmp_path / "x")
    with pytest.raises(ValueError, match="no frame files"):
        export.export_animation(rest, [], tmp_path / "x")
    with pytest.raises(ValueError, match=r"setting export.formats has bad value \('glb', 'fbx'\)"):
        export.export_animation(rest, paths, tmp_path / "x", settings=ExportSettings(formats=("glb", "fbx")))
    with pytest.raises(ValueError, match=r"setting export.up_axis has bad value 'X'"):
        export.export_animation(rest, paths, tmp_path / "x", settings=ExportSettings(up_axis="X"))
    with pytest.raises(ValueError, match=r"setting export.fps has bad value 0; allowed: a number > 0"):
        export.export_animation(rest, paths, tmp_path / "x", settings=ExportSettings(fps=0))
    with pytest.raises(ValueError, match=r"setting export.meters_per_unit has bad value -1; allowed: a number > 0"):
        export.export_animation(rest, paths, tmp_path / "x", settings=ExportSettings(meters_per_unit=-1))
    with pytest.raises(ValueError, match="needs frames or a morph basis"):
        export.write_glb(tmp_path / "x.glb", anim["V"], anim["F"])
    with pytest.raises(ValueError, match="at least 1"):
        export.morph_basis(anim["V"], anim["frames"], 0)
    with pytest.raises(ValueError, match=r"expected \(T, n, 3\)"):
        export.write_pc2(tmp_path / "x.pc2", np.zeros((0, 3, 3)))
    bad = anim["frames"].copy()
    bad[1, 4, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        export.write_mdd(tmp_path / "x.mdd", bad)
    assert not (tmp_path / "x").exists() or not any((tmp_path / "x").iterdir())


def test_export_command(anim, tmp_path, capsys):
    from transplant.cli import commands as cli

    out = tmp_path / "cli"
    rc = cli.main(["export", "--rest", str(anim["rest"]), "--frames", *map(str, anim["paths"]), "--out-dir", str(out), "--formats", "pc2", "glb", "--log", str(tmp_path / "e.log")])
    assert rc == 0
    assert sorted(p.name for p in out.iterdir()) == ["animation.glb", "animation.pc2", "export.json"]
    assert "wrote" in (tmp_path / "e.log").read_text()
    rc = cli.main(["export", "--rest", str(tmp_path / "missing.obj"), "--frames", str(anim["paths"][0]), "--out-dir", str(out)])
    assert rc == 2
    assert "missing.obj does not exist" in capsys.readouterr().err


# --------------------------------------------------------------------------- real clients


def _node_validator():
    node = shutil.which("node")
    if node is None:
        pytest.skip("node is not installed (scripts/system-packages.sh installs Debian's nodejs when run as root)")
    if not (NODE_MODULES / "gltf-validator").is_dir():
        pytest.skip(f"the Khronos glTF validator is not in {NODE_MODULES}; run `bash scripts/system-packages.sh` (make setup) to install it from npm")
    return node


def test_glb_passes_the_khronos_validator(anim):
    node = _node_validator()
    files = [str(anim["dir"] / "animation.glb"), str(anim["dir"] / "animation-pca.glb")]
    env = dict(os.environ, NODE_PATH=str(NODE_MODULES))
    p = subprocess.run([node, str(ROOT / "scripts" / "node" / "validate-gltf.js"), *files], capture_output=True, text=True, env=env, timeout=120)
    reports = [json.loads(line) for line in p.stdout.splitlines()]
    assert len(reports) == 2, p.stderr
    for r in reports:
        assert r["errors"] == 0, r["messages"]
        assert r["warnings"] == 0, r
    assert p.returncode == 0


def _blender():
    exe = shutil.which("blender")
    if exe is None:
        pytest.skip("blender is not installed (scripts/system-packages.sh installs Debian's blender when run as root)")
    p = subprocess.run([exe, "-b", "--factory-startup", "--python-expr", "import numpy"], capture_output=True, text=True, timeout=120)
    if "Error" in p.stdout + p.stderr and "numpy" in p.stdout + p.stderr:
        pytest.skip("Blender's Python has no numpy (Debian package python3-numpy); its glTF importer needs it")
    return exe


BLENDER_FRAMES = [0, 1, 3, 5]


def _bpy_module():
    """This interpreter runs Blender as the bpy module (4.2 has USD and Alembic; `make setup` installs it)."""
    import importlib.util

    spec = importlib.util.find_spec("bpy")
    if spec is None or spec.origin in (None, "namespace"):
        pytest.skip("the bpy module is not installed (make setup installs bpy 4.2.0)")
    return [sys.executable]


@pytest.fixture(scope="module", params=["blender", "bpy"])
def blender_result(request, anim, tmp_path_factory):
    """Evaluated vertices of Blender's imports (tests/blender/evaluate_exports.py), one run of each Blender.

    ``blender``: Debian's Blender 3.4 executable (no USD importer);
    ``bpy``: Blender 4.2 as this interpreter's Python module.
    """
    run = [_blender(), "-b", "--factory-startup", "--python"] if request.param == "blender" else _bpy_module()
    d, out = anim["dir"], tmp_path_factory.mktemp("blender") / "blender.npz"
    cmd = [*run, str(ROOT / "tests" / "blender" / "evaluate_exports.py"), "--", str(out), str(FPS), ",".join(map(str, BLENDER_FRAMES))]
    cmd += [str(d / export.FILENAMES[f]) for f in ("obj", "pc2", "mdd", "usd", "glb")]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert out.exists(), p.stdout[-3000:] + p.stderr[-3000:]
    return np.load(out)


@pytest.mark.slow
def test_blender_imports_obj_with_mesh_cache_and_glb(anim, blender_result):
    r = blender_result
    assert int(r["obj_uv_layers"]) == 1  # rest.obj's UVs arrive as a UV map
    assert int(r["glb_shape_keys"]) == 1 + 6  # basis + one per frame
    for f in BLENDER_FRAMES:
        truth = anim["frames"][f]
        np.testing.assert_allclose(r[f"pc2_{f}"], truth, atol=1e-6, err_msg=f"Mesh Cache PC2, frame {f}")
        np.testing.assert_allclose(r[f"mdd_{f}"], truth, atol=1e-6, err_msg=f"Mesh Cache MDD, frame {f}")
        # Blender's glTF importer turns glTF's +Y up into its +Z up: (x, y, z) -> (x, -z, y)
        g = r[f"glb_{f}"]
        np.testing.assert_allclose(np.column_stack([g[:, 0], g[:, 2], -g[:, 1]]), truth, atol=2e-6, err_msg=f"glTF import, frame {f}")


@pytest.mark.slow
def test_blender_imports_usd(anim, blender_result):
    r = blender_result
    if not bool(r["has_usd"]):
        pytest.skip("this Blender was built without USD (Debian's blender 3.4 is: bpy.app.build_options.usd is False); the USD file is checked with pxr.Usd and the usd-core validators only")
    assert int(r["usd_uv_layers"]) == 1
    for f in BLENDER_FRAMES:
        np.testing.assert_allclose(r[f"usd_{f}"], anim["frames"][f], atol=1e-6, err_msg=f"USD import, frame {f}")


@pytest.mark.slow
def test_real_cactus_animation_through_the_validator_and_blender(shared_data, tmp_path):
    """The 19 cactus poses as an animation: struct readers, USD validators, glTF validator, and Blender's evaluated PC2/MDD/glb equal the poses."""
    # cactus: provided by Olga Sorkine-Hornung; from Botsch & Sorkine, "On Linear Variational Surface
    # Deformation Methods", IEEE TVCG 14(1), 2008
    poses = [shared_data / "cactus" / f"cactus{k}.ply" for k in range(19)]
    if not all(p.is_file() for p in poses):
        pytest.skip("the cactus poses are not in ../shared/data/cactus")
    truth = np.stack([read_mesh(p).V for p in poses])
    out = tmp_path / "cactus"
    export.export_animation(poses[0], poses, out, settings=ExportSettings(formats=("obj", "pc2", "mdd", "usd", "glb")))
    np.testing.assert_allclose(read_pc2(out / "animation.pc2")[0], truth, atol=1e-6)
    np.testing.assert_allclose(read_mdd(out / "animation.mdd")[0], truth, atol=1e-6)
    assert _usd_validation_errors(out / "animation.usdc") == []
    node = _node_validator()
    env = dict(os.environ, NODE_PATH=str(NODE_MODULES))
    p = subprocess.run([node, str(ROOT / "scripts" / "node" / "validate-gltf.js"), str(out / "animation.glb")], capture_output=True, text=True, env=env, timeout=120)
    assert json.loads(p.stdout)["errors"] == 0, p.stdout
    _, rebuilt, _, _ = glb_frames(out / "animation.glb")
    np.testing.assert_allclose(rebuilt, truth, atol=2e-6)
    exe = _blender()
    frames = [0, 7, 18]
    npz = tmp_path / "b.npz"
    cmd = [exe, "-b", "--factory-startup", "--python", str(ROOT / "tests" / "blender" / "evaluate_exports.py"), "--", str(npz), str(FPS), ",".join(map(str, frames))]
    cmd += [str(out / export.FILENAMES[f]) for f in ("obj", "pc2", "mdd", "usd", "glb")]
    run = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert npz.exists(), run.stdout[-3000:] + run.stderr[-3000:]
    r = np.load(npz)
    for f in frames:
        np.testing.assert_allclose(r[f"pc2_{f}"], truth[f], atol=1e-6)
        np.testing.assert_allclose(r[f"mdd_{f}"], truth[f], atol=1e-6)
        g = r[f"glb_{f}"]
        np.testing.assert_allclose(np.column_stack([g[:, 0], g[:, 2], -g[:, 1]]), truth[f], atol=2e-6)


def test_export_with_a_basis_tolerance(anim, tmp_path):
    res = export.export_animation(anim["rest"], anim["paths"], tmp_path / "tol", settings=ExportSettings(formats=("glb-pca",), pca_components=6, pca_rms_tolerance=1e-3))
    info = json.loads((tmp_path / "tol" / "export.json").read_text())
    assert info["pca"]["rms_error_of_diagonal"] <= 1e-3
    K = info["pca"]["components"]
    assert K == len(res.basis.targets) and 1 <= K <= 6
    if K > 1:  # one target fewer would miss the tolerance
        diag = np.linalg.norm(np.ptp(anim["V"], axis=0))
        assert export.morph_basis(anim["V"], anim["frames"], K - 1).rms_error > 1e-3 * diag


def test_transplant_export_console_command_equals_the_interpreter_run(anim, tmp_path):
    """`transplant export` (the console script) and `python -m transplant.cli export` (as the rules run it) write the same files."""
    import sys

    exe = Path(sys.executable).with_name("transplant")
    if not exe.exists():
        pytest.skip("the console script is not installed beside this interpreter")
    args = ["--rest", str(anim["rest"]), "--frames", *map(str, anim["paths"]), "--formats", "obj", "pc2"]
    console = subprocess.run([str(exe), "export", *args, "--out-dir", str(tmp_path / "a")], capture_output=True, text=True, timeout=120)
    assert console.returncode == 0, console.stderr
    module = subprocess.run([sys.executable, "-m", "transplant.cli", "export", *args, "--out-dir", str(tmp_path / "b")],
                            capture_output=True, text=True, timeout=120)
    assert module.returncode == 0, module.stderr
    for name in ("rest.obj", "animation.pc2"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()
    usage = subprocess.run([str(exe), "export", "--help"], capture_output=True, text=True, timeout=60)
    assert usage.returncode == 0 and usage.stdout.startswith("usage: transplant export")
    bad = subprocess.run([str(exe), "export", "--rest", str(tmp_path / "missing.obj"), "--frames", str(anim["paths"][0]),
                          "--out-dir", str(tmp_path / "c")], capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "missing.obj" in bad.stderr
