import logging

import numpy as np
import pytest

from transplant.io import meshio as io


def _tetra():
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=float)
    F = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    return V, F


@pytest.mark.parametrize("suffix", [".ply", ".obj", ".off"])
def test_mesh_round_trip_keeps_vertex_order(tmp_path, suffix):
    V, F = _tetra()
    V = V[[2, 0, 3, 1]]
    F = np.array([[1, 0, 3], [1, 3, 2], [1, 2, 0], [3, 0, 2]])
    path = tmp_path / f"m{suffix}"
    io.write_mesh(path, V, F)
    m = io.read_mesh(path)
    np.testing.assert_allclose(m.V, V, atol=1e-6)
    np.testing.assert_array_equal(m.F, F)


@pytest.mark.parametrize("suffix", [".ply", ".xyz", ".npy"])
@pytest.mark.parametrize("with_normals", [True, False])
def test_points_round_trip(tmp_path, suffix, with_normals):
    rng = np.random.default_rng(7)
    P = rng.normal(size=(50, 3))
    N = rng.normal(size=(50, 3))
    N /= np.linalg.norm(N, axis=1, keepdims=True)
    path = tmp_path / f"p{suffix}"
    io.write_points(path, P, N if with_normals else None)
    ps = io.read_points(path)
    np.testing.assert_allclose(ps.points, P, atol=1e-5)  # float32 in PLY
    if with_normals:
        np.testing.assert_allclose(ps.normals, N, atol=1e-5)
    else:
        assert ps.normals is None


def test_ascii_ply_with_normals(tmp_path):
    path = tmp_path / "a.ply"
    path.write_text(
        "ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\n"
        "property float nx\nproperty float ny\nproperty float nz\nend_header\n0 0 0 0 0 1\n1 2 3 0 1 0\n"
    )
    ps = io.read_points(path)
    np.testing.assert_allclose(ps.points, [[0, 0, 0], [1, 2, 3]])
    np.testing.assert_allclose(ps.normals, [[0, 0, 1], [0, 1, 0]])


def test_nan_rows_are_dropped(tmp_path):
    P = np.array([[0, 0, 0], [np.nan, 1, 1], [1, 1, 1.0]])
    np.save(tmp_path / "s.npy", P)
    ps = io.read_points(tmp_path / "s.npy")
    assert len(ps.points) == 2


def test_empty_scan_names_file(tmp_path):
    path = tmp_path / "frame_012.xyz"
    path.write_text("")
    with pytest.raises(ValueError, match="frame_012.xyz"):
        io.read_points(path)
    np.save(tmp_path / "e.npy", np.zeros((0, 3)))
    with pytest.raises(ValueError, match="0 points"):
        io.read_points(tmp_path / "e.npy")


def test_all_nan_scan(tmp_path):
    np.save(tmp_path / "n.npy", np.full((5, 3), np.nan))
    with pytest.raises(ValueError, match="no finite point"):
        io.read_points(tmp_path / "n.npy")


def test_unreadable_and_missing_files(tmp_path):
    bad = tmp_path / "bad.ply"
    bad.write_bytes(b"this is not a ply file at all\n\x00\x01")
    with pytest.raises(ValueError, match="bad.ply"):
        io.read_mesh(bad)
    with pytest.raises(ValueError, match="does not exist"):
        io.read_points(tmp_path / "missing.ply")
    (tmp_path / "x.fbx").write_text("Kaydara")
    with pytest.raises(ValueError, match="unsupported format"):
        io.read_mesh(tmp_path / "x.fbx")
    (tmp_path / "x.stl").write_text("solid")  # STL is read, and an empty one says so
    with pytest.raises(ValueError, match=r"x\.stl has no triangles"):
        io.read_mesh(tmp_path / "x.stl")
    (tmp_path / "cols.xyz").write_text("1 2\n3 4\n")
    with pytest.raises(ValueError, match=r"expected \(n, 3\)"):
        io.read_points(tmp_path / "cols.xyz")


def test_mesh_without_faces_and_nan_mesh(tmp_path):
    p = tmp_path / "pts.ply"
    io.write_points(p, np.eye(3))
    with pytest.raises(ValueError, match="no triangles"):
        io.read_mesh(p)
    V, F = _tetra()
    V[1, 0] = np.nan
    p2 = tmp_path / "nan.obj"
    p2.write_text("v 0 0 0\nv nan 0 0\nv 0 1 0\nf 1 2 3\n")
    with pytest.raises(ValueError, match="NaN"):
        io.read_mesh(p2)


def test_natural_order():
    assert sorted(["10", "2", "1", "frame_100", "frame_20"], key=io.natural_key) == ["1", "2", "10", "frame_20", "frame_100"]


def test_atomic_write_leaves_no_partial_file(tmp_path):
    target = tmp_path / "out.npy"
    with pytest.raises(RuntimeError):
        with io.atomic_path(target) as tmp:
            np.save(tmp, np.zeros(3))
            raise RuntimeError("interrupted")
    assert not target.exists()
    assert list(tmp_path.iterdir()) == []


def test_meshes_keep_double_precision_far_from_the_origin(tmp_path):
    # a mesh 1e7 units from the origin (georeferenced or millimetre data):
    # single precision would move its vertices by up to 0.5 units
    from transplant.io.meshio import read_mesh, write_mesh

    rng = np.random.default_rng(3)
    V = 1e7 + rng.random((20, 3))
    F = np.array([[0, 1, 2], [2, 3, 4], [5, 6, 7]])
    for ext in ("ply", "obj", "off"):
        write_mesh(tmp_path / f"m.{ext}", V, F)
        m = read_mesh(tmp_path / f"m.{ext}")
        assert np.array_equal(m.F, F)
        assert np.abs(m.V - V).max() <= 1e-15 * 1e7 * 4, ext


def test_write_like_keeps_double_precision_and_attributes(tmp_path):
    import trimesh

    from transplant.io.meshio import load_trimesh
    from transplant.transfer.target import write_like

    tm = trimesh.creation.icosphere(1)
    uv = np.column_stack([np.linspace(0, 1, len(tm.vertices)), np.linspace(1, 0, len(tm.vertices))])
    tm.visual = trimesh.visual.TextureVisuals(uv=uv)
    tm.export(tmp_path / "t.ply")
    template = load_trimesh(tmp_path / "t.ply")
    V = 5e6 + np.asarray(template.vertices) * 1e-3
    write_like(tmp_path / "out.ply", template, V)
    out = load_trimesh(tmp_path / "out.ply")
    assert np.abs(np.asarray(out.vertices) - V).max() <= 1e-8
    assert np.array_equal(np.asarray(out.faces), np.asarray(template.faces))
    np.testing.assert_allclose(np.asarray(out.visual.uv), np.asarray(template.visual.uv), atol=1e-6)


def test_nan_rows_dropped_are_logged_with_count_and_file(tmp_path, caplog):
    P = np.array([[0, 0, 0], [np.nan, 1, 1], [1, 1, 1.0], [2, np.inf, 0]])
    np.save(tmp_path / "frame_007.npy", P)
    with caplog.at_level(logging.WARNING, logger="transplant.io.meshio"):
        ps = io.read_points(tmp_path / "frame_007.npy")
    assert len(ps.points) == 2
    assert "dropped 2 of 4 points" in caplog.text and "frame_007.npy" in caplog.text


def test_zero_length_normals_are_logged_and_ignored(tmp_path, caplog):
    A = np.array([[0, 0, 0, 0, 0, 1], [1, 0, 0, 0, 0, 0], [0, 1, 0, 0, 0, 1.0]])
    np.save(tmp_path / "z.npy", A)
    with caplog.at_level(logging.WARNING, logger="transplant.io.meshio"):
        ps = io.read_points(tmp_path / "z.npy")
    assert ps.normals is None
    assert "1 normals have zero length" in caplog.text and "z.npy" in caplog.text


def _binary_ply(path, rec, order="<", extra_element=False):
    names = rec.dtype.names
    types = {"f4": "float", "f8": "double", "u1": "uchar", "i4": "int"}
    header = f"ply\nformat {'binary_little_endian' if order == '<' else 'binary_big_endian'} 1.0\ncomment test\n"
    header += f"element vertex {len(rec)}\n"
    header += "".join(f"property {types[rec.dtype[n].str[1:]]} {n}\n" for n in names)
    if extra_element:
        header += "element face 0\nproperty list uchar int vertex_indices\n"
    header += "end_header\n"
    path.write_bytes(header.encode() + rec.tobytes())


@pytest.mark.parametrize("order", ["<", ">"])
def test_binary_ply_with_mixed_properties(tmp_path, order):
    """Doubles, colours and big-endian files take the memory-mapped path and read exactly."""
    rng = np.random.default_rng(7)
    n = 100
    dt = [("x", order + "f8"), ("y", order + "f8"), ("z", order + "f8"), ("red", "u1"),
          ("nx", order + "f4"), ("ny", order + "f4"), ("nz", order + "f4"), ("quality", order + "i4")]
    rec = np.zeros(n, dtype=dt)
    P = rng.normal(size=(n, 3))
    N = rng.normal(size=(n, 3))
    N /= np.linalg.norm(N, axis=1, keepdims=True)
    for k, c in enumerate("xyz"):
        rec[c] = P[:, k]
        rec["n" + c] = N[:, k]
    _binary_ply(tmp_path / "m.ply", rec, order, extra_element=True)
    ps = io.read_points(tmp_path / "m.ply")
    np.testing.assert_array_equal(ps.points, P)
    np.testing.assert_allclose(ps.normals, N, atol=1e-6)


def test_truncated_binary_ply_names_file(tmp_path):
    rec = np.zeros(10, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4")])
    _binary_ply(tmp_path / "cut.ply", rec)
    data = (tmp_path / "cut.ply").read_bytes()
    (tmp_path / "cut.ply").write_bytes(data[:-7])
    with pytest.raises(ValueError, match=r"cut.ply is truncated"):
        io.read_points(tmp_path / "cut.ply")


def test_npy_of_strings_is_rejected(tmp_path):
    np.save(tmp_path / "s.npy", np.array([["a", "b", "c"]]))
    with pytest.raises(ValueError, match="s.npy.*as numbers"):
        io.read_points(tmp_path / "s.npy")


# --- the numpy reader of the package's own PLY layout (io.read_ply_mesh) ---------------


def _sphere():
    import trimesh

    tm = trimesh.creation.icosphere(subdivisions=1)
    return np.asarray(tm.vertices), np.asarray(tm.faces)


def test_own_ply_is_read_without_trimesh(tmp_path, monkeypatch):
    """write_mesh's files are read bit-exactly by the numpy reader; trimesh is not imported."""
    import sys

    V, F = _sphere()
    V = 1e4 + V * np.pi  # every bit of a double must survive
    io.write_mesh(tmp_path / "m.ply", V, F)
    monkeypatch.setitem(sys.modules, "trimesh", None)  # `import trimesh` now fails
    m = io.read_mesh(tmp_path / "m.ply")
    assert m.V.dtype == np.float64 and m.F.dtype == np.int64
    np.testing.assert_array_equal(m.V, V)
    np.testing.assert_array_equal(m.F, F)


def test_own_ply_keeps_colours_uvs_and_attributes(tmp_path):
    rng = np.random.default_rng(7)
    V, F = _sphere()
    n = len(V)
    colors, uv = rng.integers(0, 256, (n, 4), dtype=np.uint8), rng.random((n, 2))
    attrs = {"quality": rng.random(n), "label": rng.integers(-5, 5, n).astype(np.int16)}
    data = io.ply_bytes(V, F, colors=colors, uv=uv, vertex_attributes=attrs)
    (tmp_path / "c.ply").write_bytes(data)
    own = io.read_ply_mesh(tmp_path / "c.ply")
    assert own is not None
    np.testing.assert_array_equal(own.V, V)
    np.testing.assert_array_equal(own.F, F)
    for k, c in enumerate(("red", "green", "blue", "alpha")):
        np.testing.assert_array_equal(own.vertex[c], colors[:, k])
    np.testing.assert_array_equal(own.vertex["s"], uv[:, 0].astype(np.float32))
    np.testing.assert_array_equal(own.vertex["quality"], attrs["quality"])
    np.testing.assert_array_equal(own.vertex["label"], attrs["label"])
    # rewriting with new positions gives what ply_bytes writes for them, every property kept
    V2 = V * 2.0 - 1.0
    assert own.ply_bytes(V2) == io.ply_bytes(V2, F, colors=colors, uv=uv, vertex_attributes=attrs)
    assert own.ply_bytes(V) == data
    with pytest.raises(ValueError, match=r"V has shape \(3, 3\)"):
        own.ply_bytes(V[:3])


def _trimesh_export(path, V, F, **kw):
    import trimesh

    trimesh.Trimesh(V, F, process=False).export(path, **kw)


@pytest.mark.parametrize("kind", ["ascii", "float32", "quads", "extra element", "big endian", "uchar indices"])
def test_other_plys_fall_back_to_trimesh(tmp_path, kind):
    """Files not in the own layout give None from read_ply_mesh and are read by trimesh as before."""
    V, F = _sphere()
    path = tmp_path / "m.ply"
    expect_F = F
    if kind == "ascii":
        _trimesh_export(path, V, F, encoding="ascii")
    elif kind == "float32":
        _trimesh_export(path, V, F)  # trimesh writes float vertices
    elif kind == "quads":
        quad = np.array([[0, 1, 2, 3]])
        V = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0.0]])
        rec = np.zeros(4, dtype=[("x", "<f8"), ("y", "<f8"), ("z", "<f8")])
        rec["x"], rec["y"], rec["z"] = V.T
        faces = np.zeros(1, dtype=[("count", "u1"), ("index", "<i4", (4,))])
        faces["count"], faces["index"] = 4, quad
        header = ("ply\nformat binary_little_endian 1.0\nelement vertex 4\nproperty double x\nproperty double y\n"
                  "property double z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n")
        path.write_bytes(header.encode() + rec.tobytes() + faces.tobytes())
        expect_F = None  # triangulated by the loader
    elif kind == "extra element":
        data = io.ply_bytes(V, F)
        head, body = data.split(b"end_header\n")
        path.write_bytes(head + b"element camera 1\nproperty float k\nend_header\n" + body + np.float32(1).tobytes())
    elif kind == "big endian":
        data = io.ply_bytes(V, F)
        head, body = data.split(b"end_header\n")
        n = len(V)
        vert = np.frombuffer(body[: 24 * n], dtype="<f8").astype(">f8")
        faces = np.frombuffer(body[24 * n :], dtype=[("count", "u1"), ("index", "<i4", (3,))]).astype([("count", "u1"), ("index", ">i4", (3,))])
        path.write_bytes(head.replace(b"binary_little_endian", b"binary_big_endian") + b"end_header\n" + vert.tobytes() + faces.tobytes())
    else:  # list uchar uchar: another index type
        data = io.ply_bytes(V, F)
        head, body = data.split(b"end_header\n")
        faces = np.zeros(len(F), dtype=[("count", "u1"), ("index", "u1", (3,))])
        faces["count"], faces["index"] = 3, F
        path.write_bytes(head.replace(b"list uchar int", b"list uchar uchar") + b"end_header\n" + body[: 24 * len(V)] + faces.tobytes())
    assert io.read_ply_mesh(path) is None
    m = io.read_mesh(path)
    np.testing.assert_allclose(m.V, V, atol=1e-6)
    if expect_F is not None:
        np.testing.assert_array_equal(m.F, expect_F)
    else:
        assert m.F.shape == (2, 3)


def test_truncated_own_ply_names_the_file(tmp_path):
    V, F = _sphere()
    io.write_mesh(tmp_path / "cut.ply", V, F)
    data = (tmp_path / "cut.ply").read_bytes()
    for keep in (len(data) - 5, len(data) - 13 * len(F) - 3):  # in the faces, in the vertices
        (tmp_path / "cut.ply").write_bytes(data[:keep])
        with pytest.raises(ValueError, match=r"mesh file .*cut\.ply is truncated: .*re-export it"):
            io.read_mesh(tmp_path / "cut.ply")


def test_own_ply_with_a_face_index_out_of_range_names_the_file(tmp_path):
    V, F = _sphere()
    F = F.copy()
    F[3, 1] = len(V)
    (tmp_path / "bad.ply").write_bytes(io.ply_bytes(V, F))
    with pytest.raises(ValueError, match=rf"bad\.ply has face indices from 0 to {len(V)} but {len(V)} vertices"):
        io.read_mesh(tmp_path / "bad.ply")


def test_own_ply_without_faces_has_no_triangles(tmp_path):
    V, _ = _sphere()
    (tmp_path / "v.ply").write_bytes(io.ply_bytes(V, np.zeros((0, 3), dtype=int)))
    with pytest.raises(ValueError, match="v.ply has no triangles"):
        io.read_mesh(tmp_path / "v.ply")


def test_write_like_with_an_own_ply_template(tmp_path):
    """The transplant command's path for targets in the own layout: colours kept as stored, PLY only."""
    from transplant.transfer.target import write_like

    rng = np.random.default_rng(7)
    V, F = _sphere()
    colors = rng.integers(0, 256, (len(V), 3), dtype=np.uint8)
    (tmp_path / "t.ply").write_bytes(io.ply_bytes(V, F, colors=colors))
    template = io.read_ply_mesh(tmp_path / "t.ply")
    V2 = 5e6 + V * 1e-3
    write_like(tmp_path / "out.ply", template, V2)
    out = io.read_ply_mesh(tmp_path / "out.ply")
    np.testing.assert_array_equal(out.V, V2)
    np.testing.assert_array_equal(out.F, F)
    assert out.vertex.dtype.names == ("x", "y", "z", "red", "green", "blue")
    np.testing.assert_array_equal(out.vertex["green"], colors[:, 1])
    with pytest.raises(ValueError, match=r"a\.obj from a PlyMesh template: it writes \.ply only"):
        write_like(tmp_path / "a.obj", template, V2)
    with pytest.raises(ValueError, match="V has shape"):
        write_like(tmp_path / "a.ply", template, V2[:-1])


def test_an_output_replaces_a_link_planted_in_its_place(tmp_path):
    outside = tmp_path / "outside.csv"
    outside.write_text("someone else's file\n")
    out = tmp_path / "results" / "m.ply"
    out.parent.mkdir()
    out.symlink_to(outside)
    io.write_mesh(out, np.eye(3), np.array([[0, 1, 2]]))
    assert outside.read_text() == "someone else's file\n"
    assert not out.is_symlink() and len(io.read_mesh(out).V) == 3


def test_obj_with_tab_separators_reads(tmp_path):
    path = tmp_path / "tab.obj"
    path.write_text("v\t0 0 0\nv\t1\t0\t0\nv 0 1 0\nv 0 0 1\nf\t1 3 2\nf 1\t2 4\nf 1 4 3\nf 2 3 4\n")
    m = io.read_mesh(path)
    assert m.V.shape == (4, 3) and m.F.shape == (4, 3)


def test_a_full_disk_names_the_output_and_the_fix(tmp_path):
    """A write onto a full file system (a 64 KB tmpfs in a private mount namespace) gives one line, no partial file."""
    import shutil
    import subprocess
    import sys

    if not shutil.which("unshare") or subprocess.run(["unshare", "-rm", "true"], capture_output=True).returncode != 0:
        pytest.skip("needs unshare -rm (user and mount namespaces) to mount a small tmpfs")
    full = tmp_path / "full"
    full.mkdir()
    import shlex

    code = (
        "import numpy as np; from transplant.io import meshio as io; "
        f"io.write_mesh({str(full / 'big.ply')!r}, np.random.rand(20000, 3), np.array([[0, 1, 2]]))"
    )
    script = f"mount -t tmpfs -o size=64k tmpfs {full} && {sys.executable} -c {shlex.quote(code)}; ls -A {full}"
    proc = subprocess.run(["unshare", "-rm", "sh", "-c", script], capture_output=True, text=True)
    assert "OutputError: [Errno 28] cannot write " in proc.stderr and "big.ply: no space left on the device; free space" in proc.stderr
    assert proc.stdout.strip() == ""  # the temporary file is gone
