"""The target asset as it was given (transplant.io.asset): corners, seams, welds, materials, and the files the workflow writes for it.

The test asset is made here: an icosphere whose faces fall into four UV
charts (by the signs of x and y of their centres), each mapped into one
quadrant of a 64 x 64 PNG with four distinct colours, so every chart border
is a UV seam. It is written as a textured OBJ (one ``v`` per vertex, corners
with their own ``vt``), and split along the seams as a PLY and a glb (one
vertex per vertex and chart), as DCC tools export them.
"""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
import trimesh
from PIL import Image

from transplant.export import animation as export
from transplant.io.asset import read_asset, read_obj, weld_vertices
from transplant.io.meshio import read_mesh, write_mesh
from transplant.settings import ExportSettings

ROOT = Path(__file__).resolve().parents[1]
#: the texture's quadrant colours (u < .5, v < .5), (u >= .5, v < .5), (u < .5, v >= .5), (u >= .5, v >= .5)
COLOURS = np.array([[220, 30, 30], [30, 200, 40], [40, 60, 230], [240, 220, 20]], dtype=np.uint8)


def texture_png(path: Path) -> Path:
    """A 64 x 64 PNG of four solid quadrants (:data:`COLOURS`); the image's top row is v = 1."""
    A = np.zeros((64, 64, 3), dtype=np.uint8)
    A[32:, :32], A[32:, 32:], A[:32, :32], A[:32, 32:] = COLOURS  # rows from the top: v >= .5 is the upper half
    Image.fromarray(A).save(path)
    return path


def textured_sphere(subdivisions: int = 2):
    """(V, F, uv (m, 3, 2), chart (m,)): an icosphere with four UV charts, seams along the chart borders."""
    m = trimesh.creation.icosphere(subdivisions=subdivisions)
    V, F = np.asarray(m.vertices), np.asarray(m.faces)
    c = V[F].mean(axis=1)
    chart = (c[:, 0] >= 0).astype(int) + 2 * (c[:, 1] >= 0).astype(int)  # all four are seen from +z
    origin = np.array([[0.0, 0.0], [0.5, 0.0], [0.0, 0.5], [0.5, 0.5]])[chart]
    P = V[F]  # (m, 3, 3) corner positions
    uv = origin[:, None, :] + 0.25 + 0.2 * np.stack([P[..., 2], 0.5 * (P[..., 0] + P[..., 1])], axis=-1)
    return V, F, uv, chart


def write_textured_obj(folder: Path, V, F, uv) -> Path:
    """target.obj (+ target.mtl, texture.png): v in order, per-corner vt, smooth vn per vertex."""
    folder.mkdir(parents=True, exist_ok=True)
    texture_png(folder / "texture.png")
    (folder / "target.mtl").write_text("newmtl skin\nKd 1 1 1\nmap_Kd texture.png\n")
    vt, ti = np.unique(uv.reshape(-1, 2), axis=0, return_inverse=True)
    N = trimesh.Trimesh(V, F, process=False).vertex_normals
    lines = ["mtllib target.mtl", "o target"]
    lines += [f"v {x!r} {y!r} {z!r}" for x, y, z in V.tolist()]
    lines += [f"vt {u!r} {v!r}" for u, v in vt.tolist()]
    lines += [f"vn {x!r} {y!r} {z!r}" for x, y, z in N.tolist()]
    lines.append("usemtl skin")
    T = ti.reshape(-1, 3) + 1
    lines += [" ".join(["f"] + [f"{F[f, j] + 1}/{T[f, j]}/{F[f, j] + 1}" for j in range(3)]) for f in range(len(F))]
    (folder / "target.obj").write_text("\n".join(lines) + "\n")
    return folder / "target.obj"


def split_along_seams(V, F, uv, chart):
    """One vertex per (vertex, chart): the layout of a PLY or glb a DCC tool writes. Returns (Vs, Fs, uv per vertex, original vertex)."""
    key = F * 4 + chart[:, None]
    keys, inverse = np.unique(key.ravel(), return_inverse=True)
    Fs = inverse.reshape(-1, 3)
    uvs = np.zeros((len(keys), 2))
    uvs[Fs.ravel()] = uv.reshape(-1, 2)
    return V[keys // 4], Fs, uvs, keys // 4


@pytest.fixture(scope="module")
def assets(tmp_path_factory):
    """The textured OBJ and its seam-split PLY and glb, with their truth."""
    d = tmp_path_factory.mktemp("assets")
    V, F, uv, chart = textured_sphere()
    obj = write_textured_obj(d / "obj", V, F, uv)
    Vs, Fs, uvs, orig = split_along_seams(V, F, uv, chart)
    image = Image.open(texture_png(d / "texture.png"))
    split = trimesh.Trimesh(Vs, Fs, visual=trimesh.visual.TextureVisuals(uv=uvs, image=image), process=False)
    (d / "split.glb").write_bytes(split.export(file_type="glb"))
    ply = trimesh.exchange.ply.export_ply(split, encoding="binary", include_attributes=True)
    (d / "split.ply").write_bytes(ply.replace(b"\nelement vertex", b"\ncomment TextureFile texture.png\nelement vertex", 1))
    return {"dir": d, "obj": obj, "glb": d / "split.glb", "ply": d / "split.ply", "V": V, "F": F, "uv": uv,
            "Vs": Vs, "Fs": Fs, "uvs": uvs, "orig": orig}


# --------------------------------------------------------------------------- reading


def test_obj_keeps_its_vertex_order_and_every_corner(assets):
    a = read_asset(assets["obj"])
    np.testing.assert_array_equal(a.V, assets["V"])
    np.testing.assert_array_equal(a.F, assets["F"])
    np.testing.assert_allclose(a.uv, assets["uv"], atol=1e-15)  # two UVs at every seam vertex, as the file has them
    seam = {int(v) for v in np.unique(assets["F"]) if len(np.unique(a.uv[assets["F"] == v], axis=0)) > 1}
    assert len(seam) > 20
    assert not a.welded and a.normals is not None
    assert a.material.name == "skin" and a.material.mime == "image/png"
    assert np.array_equal(np.asarray(Image.open(__import__("io").BytesIO(a.material.texture)))[40, 8], COLOURS[0])


def test_seam_split_files_are_welded_for_the_computation(assets):
    for key in ("ply", "glb"):
        a = read_asset(assets[key])
        assert len(a.V) == len(assets["Vs"]) > len(assets["V"])  # the file's own layout
        np.testing.assert_allclose(a.uv, assets["uvs"][assets["Fs"]], atol=1e-6)
        m = a.mesh()
        assert len(m.V) == len(assets["V"]) and len(m.F) == len(assets["F"])  # one vertex per position
        # the welded mesh is closed: every edge has two triangles (no seam left)
        E = np.sort(np.concatenate([m.F[:, [0, 1]], m.F[:, [1, 2]], m.F[:, [2, 0]]]), axis=1)
        assert (np.unique(E, axis=0, return_counts=True)[1] == 2).all(), key
        np.testing.assert_array_equal(a.unweld(m.V), a.V)
        assert a.material is not None and a.material.texture is not None, key


def test_weld_tolerance_and_coincident_vertices_inside_the_surface():
    V, F, uv, chart = textured_sphere(1)
    Vs, Fs, _, orig = split_along_seams(V, F, uv, chart)
    rng = np.random.default_rng(0)
    diag = np.linalg.norm(np.ptp(Vs, axis=0))
    near = Vs + rng.normal(size=Vs.shape) * 1e-9 * diag
    w = weld_vertices(near, Fs)
    assert w.max() + 1 == len(V)
    np.testing.assert_array_equal(np.unique(np.column_stack([w, orig]), axis=0).shape[0], len(V))  # welds exactly the copies
    assert weld_vertices(Vs + rng.normal(size=Vs.shape) * 1e-3 * diag, Fs).max() + 1 == len(Vs)  # farther apart: kept
    # two closed tetrahedra touching at one point: coincident, but inside both surfaces (no open edge): not welded
    T = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    P = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]])
    np.testing.assert_array_equal(weld_vertices(np.vstack([P, -P]), np.vstack([T, T[:, ::-1] + 4])), np.arange(8))


def test_stl_and_gltf_targets_are_read(assets, tmp_path):
    m = trimesh.Trimesh(assets["V"], assets["F"], process=False)
    (tmp_path / "t.stl").write_bytes(m.export(file_type="stl"))
    s = read_mesh(tmp_path / "t.stl")  # a triangle soup: one vertex per distinct position, in order of first use
    assert len(s.V) == len(assets["V"]) and len(s.F) == len(assets["F"])
    np.testing.assert_allclose(s.V[s.F], assets["V"][assets["F"]], atol=1e-6)
    from transplant.io.inputs import inspect_mesh

    assert inspect_mesh(tmp_path / "t.stl", "target") == len(assets["V"])
    assert inspect_mesh(assets["glb"], "target") == len(assets["Vs"])
    m.export(str(tmp_path / "t.gltf"))
    assert len(read_mesh(tmp_path / "t.gltf").V) == len(assets["V"])


def test_frame_normals_follow_the_deformation(assets):
    a = read_asset(assets["obj"])
    np.testing.assert_allclose(a.frame_normals(a.V), a.normals, atol=1e-12)  # the file's own at rest
    R = trimesh.transformations.rotation_matrix(0.7, [1, 2, 3])[:3, :3]
    np.testing.assert_allclose(a.frame_normals(a.V @ R.T), a.normals @ R.T, atol=1e-9)  # turned with a rotation
    s = read_asset(assets["glb"])  # no normals in the file: smooth normals of the welded mesh, equal on both sides of a seam
    N = s.frame_normals(s.V)
    for v in np.unique(s.weld[s.F]):
        assert np.ptp(N[s.weld[s.F] == v], axis=0).max() < 1e-12


def test_bad_obj_names_the_file_and_line(tmp_path):
    p = tmp_path / "bad.obj"
    p.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 7\n")
    with pytest.raises(ValueError, match=r"bad\.obj, line 4: index 7 refers to none of the 3"):
        read_obj(p)
    p.write_text("v 0 0 zero\n")
    with pytest.raises(ValueError, match=r"bad\.obj, line 1: cannot read"):
        read_obj(p)


# --------------------------------------------------------------------------- transplanted, exported


def _twist(V, T):
    out = []
    for t in range(T):
        a = 0.8 * t / max(T - 1, 1) * V[:, 2]
        c, s = np.cos(a), np.sin(a)
        out.append(np.column_stack([c * V[:, 0] - s * V[:, 1], s * V[:, 0] + c * V[:, 1], V[:, 2] * (1 + 0.1 * t)]))
    return np.stack(out)


def transplant_onto(target: Path, folder: Path, T: int = 3):
    """Run the workflow's bind and transplant commands onto ``target``, driven by a twist of its welded mesh.

    The registered reference is the welded target itself (every vertex is
    bound), so the transplanted frame is the twist. Returns the frame paths
    and the twisted welded positions (T, n_welded, 3).
    """
    from transplant.cli.commands import main

    folder.mkdir(parents=True, exist_ok=True)
    m = read_asset(target, attributes=False).mesh()
    write_mesh(folder / "reference.ply", m.V, m.F)
    frames = _twist(m.V, T)
    inputs = []
    for t, W in enumerate(frames):
        write_mesh(folder / "retarget" / f"{t:03d}.ply", W, m.F)
        inputs.append(str(folder / "retarget" / f"{t:03d}.ply"))
    outs = [str(folder / "transplant" / f"{t:03d}.ply") for t in range(T)]
    assert main(["bind", "--registered", str(folder / "reference.ply"), "--target", str(target), "--out", str(folder / "b.npz")]) == 0
    assert main(["transplant", "--target", str(target), "--binding", str(folder / "b.npz"), "--registered", str(folder / "reference.ply"),
                 "--input", *inputs, "--out", *outs]) == 0
    return [Path(p) for p in outs], frames


@pytest.fixture(scope="module")
def exported(assets, tmp_path_factory):
    """Each target transplanted and exported in every format."""
    out = {}
    for key in ("obj", "ply", "glb"):
        d = tmp_path_factory.mktemp(f"run-{key}")
        paths, welded = transplant_onto(assets[key], d)
        export.export_animation(assets[key], paths, d / "export", settings=ExportSettings(fps=25, formats=export.FORMATS, pca_components=2))
        out[key] = {"paths": paths, "welded": welded, "dir": d / "export", "asset": read_asset(assets[key])}
    return out


def test_transplanted_frames_keep_the_files_layout_and_close_every_seam(assets, exported):
    for key, r in exported.items():
        a = r["asset"]
        for p, W in zip(r["paths"], r["welded"]):
            m = read_mesh(p)
            assert len(m.V) == len(a.V), key  # the file's vertices, in its order
            np.testing.assert_array_equal(m.F, a.F)
            np.testing.assert_allclose(m.V, W[a.weld], atol=1e-9)  # both sides of a seam at the welded vertex
            for v in range(a.n_welded):
                assert np.ptp(m.V[a.weld == v], axis=0).max() == 0.0, (key, v)


def test_exports_carry_corners_material_and_texture(assets, exported):
    from test_export import read_glb, read_obj_corners, read_pc2

    for key, r in exported.items():
        a, d = r["asset"], r["dir"]
        P, _, _ = read_pc2(d / "animation.pc2")
        assert P.shape == (3, len(a.V), 3)  # drives the original file
        v, F, vt, _ = read_obj_corners(d / "rest.obj")
        np.testing.assert_allclose(v, a.V, atol=1e-12)
        np.testing.assert_array_equal(F, a.F)
        np.testing.assert_allclose(vt, a.uv.reshape(-1, 3, 2), atol=1e-8)
        assert "map_Kd texture.png" in (d / "rest.mtl").read_text()
        shot = np.asarray(Image.open(d / "texture.png").convert("RGB"))
        assert np.array_equal(shot[40, 8], COLOURS[0]) and np.array_equal(shot[8, 40], COLOURS[3])
        doc, acc = read_glb(d / "animation.glb")
        prim = doc["meshes"][0]["primitives"][0]
        assert doc["materials"][0]["pbrMetallicRoughness"]["baseColorTexture"]["index"] == 0
        assert doc["images"][0]["mimeType"] == "image/png"
        N = acc(prim["attributes"]["NORMAL"])
        np.testing.assert_allclose(np.linalg.norm(N, axis=1), 1, atol=1e-6)
        assert all("NORMAL" in t for t in prim["targets"])
        # every glTF vertex's UV is a corner's UV of the file: the seams are kept
        tri = acc(prim["indices"]).reshape(-1, 3)
        uvg = acc(prim["attributes"]["TEXCOORD_0"])[tri]
        np.testing.assert_allclose(np.column_stack([uvg[..., 0].ravel(), 1 - uvg[..., 1].ravel()]).reshape(-1, 3, 2), a.uv, atol=1e-6)
        from pxr import Usd, UsdGeom, UsdShade

        stage = Usd.Stage.Open(str(d / "animation.usdc"))
        mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/Animation/mesh"))
        st = UsdGeom.PrimvarsAPI(mesh).GetPrimvar("st")
        np.testing.assert_allclose(np.asarray(st.ComputeFlattened()).reshape(-1, 3, 2), a.uv, atol=1e-6)
        mat, _ = UsdShade.MaterialBindingAPI(mesh.GetPrim()).ComputeBoundMaterial()
        tex = UsdShade.Shader(stage.GetPrimAtPath(mat.GetPath().AppendChild("texture")))
        assert tex.GetInput("file").Get().path == "./texture.png"
        from test_export import _usd_validation_errors

        assert _usd_validation_errors(d / "animation.usdc") == [], key


def test_textured_glb_passes_the_khronos_validator(exported):
    from test_export import NODE_MODULES, _node_validator

    node = _node_validator()
    files = [str(r["dir"] / name) for r in exported.values() for name in ("animation.glb", "animation-pca.glb")]
    env = dict(__import__("os").environ, NODE_PATH=str(NODE_MODULES))
    p = subprocess.run([node, str(ROOT / "scripts" / "node" / "validate-gltf.js"), *files], capture_output=True, text=True, env=env, timeout=120)
    reports = [json.loads(line) for line in p.stdout.splitlines()]
    assert len(reports) == len(files), p.stderr
    for r in reports:
        assert r["errors"] == 0 and r["warnings"] == 0, r["messages"]


# --------------------------------------------------------------------------- Blender


def _hues_present(path: Path, min_share: float = 0.01) -> list:
    """For each of :data:`COLOURS`, whether at least ``min_share`` of the picture's pixels are close to it."""
    A = np.asarray(Image.open(path).convert("RGB")).astype(int)
    return [bool((np.abs(A - c).max(axis=2) < 40).mean() >= min_share) for c in COLOURS.astype(int)]


@pytest.mark.slow
def test_blender_drives_the_original_files_with_the_pc2(assets, exported, tmp_path):
    """Import the user's own target files, Mesh Cache the exported PC2, and compare every face corner with the transplanted frame."""
    from test_export import _blender

    exe = _blender()
    frame = 2
    specs = [f"{k}:{assets[k]}:{exported[k]['dir'] / 'animation.pc2'}" for k in ("obj", "ply", "glb")]
    npz = tmp_path / "b.npz"
    cmd = [exe, "-b", "--factory-startup", "--python", str(ROOT / "tests" / "blender" / "original_target.py"), "--",
           str(npz), str(frame), str(tmp_path / "render"), *specs]
    run = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert npz.exists(), run.stdout[-3000:] + run.stderr[-3000:]
    r = np.load(npz)
    for key in ("obj", "ply", "glb"):
        a = exported[key]["asset"]
        truth = read_mesh(exported[key]["paths"][frame]).V  # the transplanted frame, the file's layout
        co, lv = r[f"{key}_co"], r[f"{key}_loop_vertex"]
        if key == "glb":  # the glTF importer's +Y up to +Z up, (x, y, z) -> (x, -z, y)
            truth = np.column_stack([truth[:, 0], -truth[:, 2], truth[:, 1]])
        start, total = r[f"{key}_loop_start"], r[f"{key}_loop_total"]
        assert len(co) == len(a.V) and (total == 3).all() and len(start) == len(a.F), key
        corners = start[:, None] + np.arange(3)
        np.testing.assert_array_equal(lv[corners], a.F, err_msg=key)  # the file's faces and vertex order
        np.testing.assert_allclose(co[lv[corners]], truth[a.F], atol=1e-6, err_msg=key)  # every corner where the frame has it
        # no seam opens: corners at one rest position are at one evaluated position
        rest_key = np.unique(np.round(a.V[a.F].reshape(-1, 3), 9), axis=0, return_inverse=True)[1].ravel()
        P = co[lv[corners]].reshape(-1, 3)
        spread = np.zeros(rest_key.max() + 1)
        np.maximum.at(spread, rest_key, np.linalg.norm(P - P[np.unique(rest_key, return_index=True)[1]][rest_key], axis=1))
        assert spread.max() < 1e-6, key
        # the UV of every corner is the file's
        np.testing.assert_allclose(r[f"{key}_loop_uv"][corners], a.uv, atol=1e-6, err_msg=key)
    for key in ("obj", "glb"):  # textured in Blender: the four colours are in the picture
        assert bool(r[f"{key}_textured"]), key
        assert all(_hues_present(tmp_path / f"render_{key}.png")), (key, _hues_present(tmp_path / f"render_{key}.png"))
