"""Capture formats: each written by its own library, read back through ``read_points``; bad files name themselves."""

import json

import numpy as np
import pytest

from transplant.io import capture
from transplant.io.meshio import read_points
from transplant.settings import CaptureSettings


def _cloud(n=200, seed=0):
    rng = np.random.default_rng(seed)
    P = rng.uniform(-1.0, 1.0, size=(n, 3)) * [3.0, 2.0, 1.0] + [100.0, -50.0, 7.0]
    N = rng.normal(size=(n, 3))
    return P, N / np.linalg.norm(N, axis=1, keepdims=True)


def _bad(path, text=b"this is not a point cloud\n"):
    path.write_bytes(text)
    with pytest.raises(ValueError, match=str(path).replace("\\", "\\\\")):
        read_points(path)


# --- meshes as scans ---------------------------------------------------------------------


@pytest.mark.parametrize("suffix", [".obj", ".ply", ".glb", ".off", ".stl"])
def test_a_mesh_file_is_a_scan_of_its_vertices_with_outward_normals(tmp_path, suffix):
    import trimesh

    sphere = trimesh.creation.icosphere(subdivisions=2, radius=2.0)
    sphere.apply_translation([1.0, 2.0, 3.0])
    sphere.invert()  # wound inward: the reader still gives outward normals of a closed mesh
    path = tmp_path / f"frame{suffix}"
    sphere.export(path)
    ps = read_points(path)
    assert ps.normals is not None
    # one point per vertex position (an STL stores every triangle's own corners)
    assert len(ps.points) == len(sphere.vertices)
    assert np.allclose(np.unique(np.round(ps.points, 5), axis=0), np.unique(np.round(sphere.vertices, 5), axis=0))
    radial = (ps.points - [1.0, 2.0, 3.0]) / 2.0
    assert np.einsum("ij,ij->i", ps.normals, radial).min() > 0.95


def test_an_open_mesh_keeps_the_winding_and_drops_vertices_in_no_face(tmp_path):
    path = tmp_path / "patch.obj"
    path.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 5 5 5\nf 1 2 3\n")
    ps = read_points(path)
    assert sorted(ps.points.tolist()) == [[0, 0, 0], [0, 1, 0], [1, 0, 0]]
    assert np.allclose(ps.normals, [0, 0, 1])


def test_a_ply_point_cloud_is_still_read_as_points(tmp_path):
    from transplant.io.meshio import write_points

    P, N = _cloud()
    write_points(tmp_path / "s.ply", P, N)
    ps = read_points(tmp_path / "s.ply")
    assert np.allclose(ps.points, P, atol=1e-4) and np.allclose(ps.normals, N, atol=1e-6)


def test_a_bad_mesh_scan_names_the_file(tmp_path):
    _bad(tmp_path / "broken.glb")


# --- PCD -------------------------------------------------------------------------------


@pytest.mark.parametrize("encoding", ["ascii", "binary", "binary_compressed"])
def test_pcd_written_by_pypcd4_is_read_with_normals(tmp_path, encoding):
    from pypcd4 import Encoding, PointCloud

    P, N = _cloud()
    A = np.hstack([P, N, np.arange(len(P))[:, None]]).astype(np.float32)
    pc = PointCloud.from_points(A, ("x", "y", "z", "normal_x", "normal_y", "normal_z", "intensity"), (np.float32,) * 7)
    path = tmp_path / f"scan_{encoding}.pcd"
    pc.save(path, encoding=Encoding(encoding))
    ps = read_points(path)
    assert np.allclose(ps.points, P.astype(np.float32), atol=1e-4)
    assert np.allclose(ps.normals, N, atol=1e-5)
    assert capture.count_points(path) == len(P)


def test_pcd_without_normals_gives_none(tmp_path):
    from pypcd4 import PointCloud

    P, _ = _cloud()
    PointCloud.from_xyz_points(P.astype(np.float32)).save(tmp_path / "xyz.pcd")
    ps = read_points(tmp_path / "xyz.pcd")
    assert ps.normals is None and np.allclose(ps.points, P, atol=1e-4)


def test_a_bad_pcd_names_the_file(tmp_path):
    _bad(tmp_path / "broken.pcd")


# --- E57 -------------------------------------------------------------------------------


def _quaternion_z(angle):
    return np.array([np.cos(angle / 2), 0.0, 0.0, np.sin(angle / 2)])


def test_e57_written_by_pye57_gives_every_scan_in_world_coordinates(tmp_path):
    import pye57

    P1, _ = _cloud(150, seed=1)
    P2, _ = _cloud(120, seed=2)
    path = tmp_path / "frame.e57"
    e57 = pye57.E57(str(path), mode="w")
    e57.write_scan_raw({"cartesianX": P1[:, 0], "cartesianY": P1[:, 1], "cartesianZ": P1[:, 2]})
    angle, t = np.pi / 2, np.array([10.0, 0.0, -2.0])
    e57.write_scan_raw({"cartesianX": P2[:, 0], "cartesianY": P2[:, 1], "cartesianZ": P2[:, 2]},
                       rotation=_quaternion_z(angle), translation=t)
    e57.close()
    ps = read_points(path)
    R = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    expected = np.vstack([P1, P2 @ R.T + t])
    assert ps.normals is None  # no normals in the file: estimated later
    assert np.allclose(ps.points, expected, atol=1e-4)  # pye57 stores single precision
    assert capture.count_points(path) == len(expected)


def test_e57_normals_are_turned_towards_their_scanner(tmp_path):
    """Normals of the E57 normals extension, written with libE57 as CloudCompare does."""
    import pye57
    from pye57 import libe57

    P, N = _cloud(100, seed=3)
    eye = np.array([100.0, -50.0, 20.0])
    path = tmp_path / "normals.e57"
    e57 = pye57.E57(str(path), mode="w")
    f = e57.image_file
    f.extensionsAdd("nor", "http://www.libe57.org/E57_NOR_surface_normals.txt")
    scan = libe57.StructureNode(f)
    scan.set("guid", libe57.StringNode(f, "{scan-with-normals}"))
    pose = libe57.StructureNode(f)
    rot = libe57.StructureNode(f)
    for k, v in zip("wxyz", (1.0, 0.0, 0.0, 0.0)):
        rot.set(k, libe57.FloatNode(f, v))
    tr = libe57.StructureNode(f)
    for k, v in zip("xyz", eye):
        tr.set(k, libe57.FloatNode(f, float(v)))
    pose.set("rotation", rot)
    pose.set("translation", tr)
    scan.set("pose", pose)
    proto = libe57.StructureNode(f)
    names = ["cartesianX", "cartesianY", "cartesianZ", "nor:normalX", "nor:normalY", "nor:normalZ"]
    for name in names:
        proto.set(name, libe57.FloatNode(f, 0.0, libe57.E57_DOUBLE))
    points = libe57.CompressedVectorNode(f, proto, libe57.VectorNode(f, True))
    scan.set("points", points)
    e57.data3d.append(scan)
    columns = [np.ascontiguousarray(c) for c in (*(P - eye).T, *N.T)]  # in the scan's own frame
    buffers = libe57.VectorSourceDestBuffer()
    for name, col in zip(names, columns):
        buffers.append(libe57.SourceDestBuffer(f, name, col, len(P), True, True))
    writer = points.writer(buffers)
    writer.write(len(P))
    writer.close()
    e57.close()
    ps = read_points(path)
    assert np.allclose(ps.points, P, atol=1e-9)
    assert np.allclose(np.abs(np.einsum("ij,ij->i", ps.normals, N)), 1.0)
    assert (np.einsum("ij,ij->i", ps.normals, eye - P) > 0).all()


def test_a_bad_e57_names_the_file(tmp_path):
    _bad(tmp_path / "broken.e57")


# --- LAS / LAZ ---------------------------------------------------------------------------


@pytest.mark.parametrize("suffix", [".las", ".laz"])
def test_las_and_laz_written_by_laspy_are_read(tmp_path, suffix):
    import laspy

    P, N = _cloud()
    header = laspy.LasHeader(point_format=3, version="1.2")
    header.scales = [1e-4, 1e-4, 1e-4]
    header.offsets = P.min(axis=0)
    header.add_extra_dims([laspy.ExtraBytesParams(name=n, type=np.float32) for n in ("NormalX", "NormalY", "NormalZ")])
    las = laspy.LasData(header)
    las.x, las.y, las.z = P.T
    las.NormalX, las.NormalY, las.NormalZ = N.T.astype(np.float32)
    path = tmp_path / f"scan{suffix}"
    las.write(str(path))
    ps = read_points(path)
    assert np.allclose(ps.points, P, atol=1e-4)
    assert np.allclose(ps.normals, N, atol=1e-6)
    assert capture.count_points(path) == len(P)


def test_las_without_normals_gives_none(tmp_path):
    import laspy

    P, _ = _cloud()
    las = laspy.LasData(laspy.LasHeader(point_format=0, version="1.2"))
    las.header.scales = [1e-3] * 3
    las.x, las.y, las.z = P.T
    las.write(str(tmp_path / "xyz.las"))
    assert read_points(tmp_path / "xyz.las").normals is None


def test_a_bad_las_names_the_file(tmp_path):
    _bad(tmp_path / "broken.laz")


# --- CloudCompare ASCII ------------------------------------------------------------------


@pytest.mark.parametrize(
    "suffix, sep, header",
    [(".txt", ",", "//X,Y,Z,R,G,B,Nx,Ny,Nz,Scalar field"), (".asc", " ", "X Y Z Nx Ny Nz"), (".csv", ";", "//X;Y;Z;Intensity;Nx;Ny;Nz")],
)
def test_cloudcompare_ascii_columns_are_picked_by_header_name(tmp_path, suffix, sep, header):
    P, N = _cloud()
    names = header.lstrip("/").split(sep)
    cols = {"X": P[:, 0], "Y": P[:, 1], "Z": P[:, 2], "Nx": N[:, 0], "Ny": N[:, 1], "Nz": N[:, 2]}
    table = np.column_stack([cols.get(n, np.full(len(P), 7.0)) for n in names])
    path = tmp_path / f"export{suffix}"
    path.write_text(header + "\n" + "\n".join(sep.join(f"{v:.12g}" for v in row) for row in table) + "\n")
    ps = read_points(path)
    assert np.allclose(ps.points, P, atol=1e-9) and np.allclose(ps.normals, N, atol=1e-9)
    assert capture.count_points(path) == len(P)


def test_cloudcompare_ascii_without_normal_columns_gives_none(tmp_path):
    P, _ = _cloud()
    path = tmp_path / "xyz.txt"
    path.write_text("//X,Y,Z\n" + "\n".join(",".join(map(str, p)) for p in P))
    ps = read_points(path)
    assert ps.normals is None and np.allclose(ps.points, P)


def test_headerless_text_is_still_the_plain_xyz_reader(tmp_path):
    P, N = _cloud()
    np.savetxt(tmp_path / "s.xyz", np.hstack([P, N]))
    assert np.allclose(read_points(tmp_path / "s.xyz").normals, N)


def test_a_bad_cloudcompare_ascii_names_the_file(tmp_path):
    _bad(tmp_path / "broken.asc", b"//A,B,C\n1,2,3\n")
    _bad(tmp_path / "broken2.csv", b"//X,Y,Z\n1,2,oops\n")


# --- conversion ------------------------------------------------------------------------


def test_convert_crops_in_file_coordinates_then_scales_and_turns():
    from transplant.io.meshio import PointSet

    P = np.array([[0.0, 0.0, 1000.0], [10.0, 20.0, 30.0], [5000.0, 0.0, 0.0]])
    N = np.array([[0.0, 0.0, 1.0]] * 3)
    out = capture.convert(PointSet(P, N), to_up_axis="Y", settings=CaptureSettings(crop=[[-1, -1, -1], [100, 100, 1500]], unit="mm", up_axis="Z"))
    assert np.allclose(out.points, [[0.0, 1.0, 0.0], [0.01, 0.03, -0.02]])
    assert np.allclose(out.normals, [[0, 1, 0]] * 2)
    with pytest.raises(ValueError, match="no point is inside the crop box"):
        capture.convert(PointSet(P, N), source="s.ply", settings=CaptureSettings(crop=[[-9, -9, -9], [-8, -8, -8]]))


@pytest.mark.parametrize("up", list(capture.AXES))
@pytest.mark.parametrize("to", ["Y", "Z"])
def test_up_rotation_is_a_rotation_onto_the_axis(up, to):
    R = capture.up_rotation(up, to)
    assert np.allclose(R @ R.T, np.eye(3)) and np.isclose(np.linalg.det(R), 1.0)
    assert np.allclose(R @ capture.AXES[up], capture.AXES[to])


# --- dataset keys ----------------------------------------------------------------------


def _dataset(tmp_path, names, **keys):
    from pathlib import Path

    from transplant.cli import config as tconfig

    (tmp_path / "scans").mkdir(exist_ok=True)
    for n in names:
        (tmp_path / "scans" / f"s_{n}.ply").write_text("x")
    (tmp_path / "target.ply").write_text("x")
    schema = Path(__file__).resolve().parents[1] / "workflow" / "schemas" / "config.schema.yaml"
    entry = {"scans": str(tmp_path / "scans" / "s_{frame}.ply"), "target": str(tmp_path / "target.ply"), **keys}
    cfg = tconfig.validate({"datasets": {"d": entry}}, schema)
    return tconfig.resolve_dataset("d", cfg["datasets"]["d"])


def test_frame_range_and_stride_select_the_frames(tmp_path):
    names = [f"{i:03d}" for i in range(1, 21)]
    ds = _dataset(tmp_path, names, frames=[5, 14], stride=3)
    assert ds.frames == ["005", "008", "011", "014"]
    assert ds.reference == "005"
    assert not ds.warnings  # the stride is no gap in the numbering


def test_a_named_frame_range_needs_frame_names(tmp_path):
    ds = _dataset(tmp_path, ["a", "b", "c", "d"], frames=["b", "c"])
    assert ds.frames == ["b", "c"]
    with pytest.raises(ValueError, match="frames bound 'x' is not a frame"):
        _dataset(tmp_path, ["a", "b"], frames=["a", "x"])


def test_crop_unit_and_up_axis_make_the_scans_pass_the_capture_stage(tmp_path):
    ds = _dataset(tmp_path, ["1", "2"], unit="mm", up_axis="Z", crop=[[-1, -1, -1], [1, 1, 1]])
    assert ds.capture == {"unit": "mm", "up_axis": "Z", "crop": [[-1, -1, -1], [1, 1, 1]]} and ds.converted
    plain = _dataset(tmp_path, ["1", "2"])
    assert plain.capture == {} and not plain.converted


def test_capture_keys_an_animation_or_a_bad_box_cannot_use_are_refused(tmp_path):
    from pathlib import Path

    from transplant.cli import config as tconfig

    schema = Path(__file__).resolve().parents[1] / "workflow" / "schemas" / "config.schema.yaml"
    with pytest.raises(ValueError, match=r"dataset 'a': unit apply to scans .*not to an animation dataset.*remove it"):
        tconfig.validate({"datasets": {"a": {"animation": "f{frame}.obj", "target": "t.ply", "unit": "mm"}}}, schema)
    with pytest.raises(ValueError, match=r"datasets\.d\.crop = .* is not a box: give \[\[x0, y0, z0\], \[x1, y1, z1\]\]"):
        _dataset(tmp_path, ["1", "2"], crop=[[0, 0, 0], [1, -1, 1]])


def _depth_capture(tmp_path, frames=("000", "001"), cameras=2):
    """A depth capture written by the demo's scanner: ``depth/cam{k}/{frame}.png`` and ``depth/cameras.json``."""
    from transplant.demo.animation import make_demo
    from transplant.demo.scanner import default_cameras, scan, write_depth_capture

    d = make_demo(seed=0, n_frames=8, source_vertices=600)
    cams = default_cameras(d.source_frames.reshape(-1, 3), n=cameras)
    rng = np.random.default_rng(0)
    scans = [(f, scan(d.source_frames[i], d.source_faces, cams, noise=0.0, rng=rng)) for i, f in enumerate(frames)]
    return write_depth_capture(tmp_path / "depth", scans, cams, (64, 48)), d


def _depth_dataset(tmp_path, images, check=True):
    from pathlib import Path

    from transplant.cli import config as tconfig

    (tmp_path / "target.ply").write_text("x")
    schema = Path(__file__).resolve().parents[1] / "workflow" / "schemas" / "config.schema.yaml"
    entry = {"depth": {"images": images, "cameras": str(tmp_path / "depth" / "cameras.json")}, "target": str(tmp_path / "target.ply")}
    cfg = tconfig.validate({"datasets": {"d": entry}}, schema)
    return tconfig.resolve_dataset("d", cfg["datasets"]["d"])


def test_a_depth_dataset_finds_its_frames_in_the_first_cameras_images_and_checks_every_image(tmp_path):
    from transplant.io.capture import load_cameras

    pattern, _ = _depth_capture(tmp_path)
    ds = _depth_dataset(tmp_path, pattern)
    assert ds.kind == "scans" and ds.frames == ["000", "001"] and ds.converted
    assert ds.inputs("001") == [str(tmp_path / "depth" / c / "001.png") for c in ("cam0", "cam1")]
    cams = load_cameras(tmp_path / "depth" / "cameras.json")
    from transplant.io.inputs import inspect_depth_image

    assert inspect_depth_image(ds.inputs("000")[1], cams[1]) == 64 * 48
    (tmp_path / "depth" / "cam1" / "001.png").unlink()
    with pytest.raises(ValueError, match=r"depth image .*cam1.001\.png of camera 'cam1' does not exist"):
        inspect_depth_image(ds.inputs("001")[1], cams[1])
    from PIL import Image

    Image.fromarray(np.zeros((10, 10), np.uint16)).save(tmp_path / "depth" / "cam1" / "001.png")
    with pytest.raises(ValueError, match=r"cam1.001\.png is 10 x 10 pixels but camera 'cam1' is 64 x 48; fix the cameras file"):
        inspect_depth_image(ds.inputs("001")[1], cams[1])


def test_a_depth_dataset_with_several_cameras_needs_the_camera_placeholder(tmp_path):
    _depth_capture(tmp_path)
    with pytest.raises(ValueError, match=r"key 'depth\.images' = .* has no \{camera\} placeholder but .*cameras\.json holds 2 cameras"):
        _depth_dataset(tmp_path, str(tmp_path / "depth" / "cam0" / "{frame}.png"))
    (tmp_path / "depth" / "cameras.json").write_text("{}")
    with pytest.raises(ValueError, match=r"dataset 'd', key 'depth\.cameras': depth cameras file .* has no 'cameras' map"):
        _depth_dataset(tmp_path, str(tmp_path / "depth" / "{camera}" / "{frame}.png"))


def _pcd(path, P):
    from pypcd4 import PointCloud

    PointCloud.from_xyz_points(P.astype(np.float32)).save(path)


def test_the_start_up_check_counts_every_capture_format_from_its_header(tmp_path):
    import laspy
    import pye57

    from transplant.io.inputs import inspect_points
    from transplant.io.meshio import write_mesh

    P = np.random.default_rng(0).normal(size=(50, 3))
    _pcd(tmp_path / "s.pcd", P)
    las = laspy.LasData(laspy.LasHeader(point_format=3, version="1.2"))
    las.x, las.y, las.z = P.T
    las.write(tmp_path / "s.las")
    e57 = pye57.E57(str(tmp_path / "s.e57"), mode="w")
    e57.write_scan_raw({"cartesianX": P[:, 0], "cartesianY": P[:, 1], "cartesianZ": P[:, 2]})
    e57.close()
    (tmp_path / "s.csv").write_text("//X,Y,Z\n" + "".join(f"{x},{y},{z}\n" for x, y, z in P))
    V = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])
    F = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    import trimesh

    for suffix in (".obj", ".off"):
        write_mesh(tmp_path / f"m{suffix}", V, F)
    for suffix in (".glb", ".stl"):
        trimesh.Trimesh(V, F).export(tmp_path / f"m{suffix}")
    assert [inspect_points(tmp_path / f"s{x}") for x in (".pcd", ".las", ".e57", ".csv")] == [50] * 4
    assert inspect_points(tmp_path / "m.obj") == inspect_points(tmp_path / "m.off") == inspect_points(tmp_path / "m.glb") == 4
    assert inspect_points(tmp_path / "m.stl") in (4, 12)
    (tmp_path / "bad.csv").write_text("a;b;c\n1;2;3\n")
    with pytest.raises(ValueError, match=r"bad\.csv: has no X, Y and Z columns in its header"):
        inspect_points(tmp_path / "bad.csv")
    (tmp_path / "bad.e57").write_bytes(b"not e57")
    with pytest.raises(ValueError, match=r"bad\.e57: is not a readable E57 file"):
        inspect_points(tmp_path / "bad.e57")
