from pathlib import Path

import numpy as np
import pytest
import yaml

from transplant import config as tconfig

SCHEMA = Path(__file__).resolve().parents[1] / "workflow" / "schemas" / "config.schema.yaml"


@pytest.fixture
def schema():
    return tconfig.load_schema(SCHEMA)


def _scans(tmp_path, names=("1", "2", "10")):
    d = tmp_path / "scans"
    d.mkdir()
    for n in names:
        (d / f"scan_{n}.ply").write_text("x")
    (tmp_path / "target.ply").write_text("x")
    return str(d / "scan_{frame}.ply"), str(tmp_path / "target.ply")


def test_default_config_is_valid_and_every_key_is_described(schema, repo):
    cfg = yaml.safe_load((repo / "config" / "config.yaml").read_text())
    out = tconfig.validate(cfg, schema)
    assert out["track"]["alpha"] == 1.0
    assert out["datasets"]["demo"]["reference_frame"] == "first"

    def walk(node, path):
        for key, sub in node.get("properties", {}).items():
            assert "description" in sub, f"{path}.{key} has no description"
            if sub.get("type") != "object" or "properties" not in sub:
                assert "default" in sub or path.startswith(".datasets") or key in ("scans", "animation", "demo", "template", "target", "targets", "mesh", "target_transform", "landmarks"), f"{path}.{key} has no default"
            walk(sub, f"{path}.{key}")
        extra = node.get("additionalProperties")
        if isinstance(extra, dict):
            walk(extra, f"{path}.*")

    walk(schema, "")


def test_unknown_key_is_named(schema):
    with pytest.raises(ValueError, match=r"unknown config key 'alhpa' in track"):
        tconfig.validate({"datasets": {"d": {"demo": {}}}, "track": {"alhpa": 2}}, schema)
    with pytest.raises(ValueError, match=r"unknown config key 'scan' in datasets.face"):
        tconfig.validate({"datasets": {"face": {"scan": "a/{frame}.ply", "target": "t.ply"}}}, schema)


def test_bad_value_names_dataset_key_and_value(schema):
    with pytest.raises(ValueError, match=r"datasets.d.demo.n_frames has bad value 1"):
        tconfig.validate({"datasets": {"d": {"demo": {"n_frames": 1}}}}, schema)
    with pytest.raises(ValueError, match=r"track.alpha has bad value -1"):
        tconfig.validate({"datasets": {"d": {"demo": {}}}, "track": {"alpha": -1}}, schema)
    with pytest.raises(ValueError, match=r"no \{frame\} placeholder"):
        tconfig.validate({"datasets": {"d": {"scans": "scans/a.ply", "target": "t.ply"}}}, schema)


def test_dataset_needs_one_source_and_a_target(schema):
    with pytest.raises(ValueError, match="exactly one of"):
        tconfig.validate({"datasets": {"d": {"target": "t.ply"}}}, schema)
    with pytest.raises(ValueError, match="has no 'target:'"):
        tconfig.validate({"datasets": {"d": {"scans": "s/{frame}.ply"}}}, schema)


def test_frames_in_natural_order_and_reference(tmp_path, schema):
    pattern, target = _scans(tmp_path)
    cfg = tconfig.validate({"datasets": {"d": {"scans": pattern, "target": target, "reference_frame": "2"}}}, schema)
    ds = tconfig.resolve_dataset("d", cfg["datasets"]["d"])
    assert ds.frames == ["1", "2", "10"]
    assert ds.reference == "2"
    assert ds.input("10").endswith("scan_10.ply")


def test_pattern_without_matches_and_missing_target(tmp_path, schema):
    pattern, target = _scans(tmp_path)
    cfg = tconfig.validate({"datasets": {"d": {"scans": pattern.replace("scan_", "nope_"), "target": target}}}, schema)
    with pytest.raises(ValueError, match=r"dataset 'd', key 'scans'.*matched no files"):
        tconfig.resolve_dataset("d", cfg["datasets"]["d"])
    cfg = tconfig.validate({"datasets": {"d": {"scans": pattern, "target": str(tmp_path / "gone.ply")}}}, schema)
    with pytest.raises(ValueError, match=r"target file .*gone.ply.* not found"):
        tconfig.resolve_dataset("d", cfg["datasets"]["d"])


def test_unknown_reference_frame(tmp_path, schema):
    pattern, target = _scans(tmp_path)
    cfg = tconfig.validate({"datasets": {"d": {"scans": pattern, "target": target, "reference_frame": "7"}}}, schema)
    with pytest.raises(ValueError, match=r"reference_frame '7' is not a frame"):
        tconfig.resolve_dataset("d", cfg["datasets"]["d"])


def test_chunks_bound_the_chain_length():
    frames = [str(i) for i in range(2000)]
    chained = tconfig.chunks(frames, 5, chained=True)
    assert len(chained) <= tconfig.MAX_CHAIN
    assert sum(chained, []) == frames
    assert len(tconfig.chunks(frames, 5)) == 400
    assert tconfig.chunks(["a", "b", "c"], 2) == [["a", "b"], ["c"]]


@pytest.mark.parametrize("name", ["..", ".", ".hidden", "a/b", "", "x" * 101])
def test_dataset_name_must_be_a_safe_path_component(schema, name):
    with pytest.raises(ValueError, match="not a safe directory name"):
        tconfig.validate({"datasets": {name: {"demo": {}}}}, schema)


def test_safe_dataset_names_pass(schema):
    cfg = tconfig.validate({"datasets": {"face_2024.v2-b": {"demo": {}}}}, schema)
    assert "face_2024.v2-b" in cfg["datasets"]


def test_stray_file_matching_the_pattern_is_an_error(tmp_path):
    pattern, _ = _scans(tmp_path, names=("001", "002", "001_backup"))
    with pytest.raises(ValueError, match=r"not a number: .*scan_001_backup.ply"):
        tconfig.discover_frames(pattern)
    # names without numbers are frames like any other
    (tmp_path / "x").mkdir()
    pattern, _ = _scans(tmp_path / "x", names=("a", "b"))
    assert tconfig.discover_frames(pattern) == ["a", "b"]


def test_gap_in_the_numbering_is_a_warning(tmp_path, schema):
    pattern, target = _scans(tmp_path, names=("001", "002", "004", "007"))
    cfg = tconfig.validate({"datasets": {"d": {"scans": pattern, "target": target}}}, schema)
    ds = tconfig.resolve_dataset("d", cfg["datasets"]["d"])
    assert ds.frames == ["001", "002", "004", "007"]
    assert ds.warnings == [
        "dataset 'd': frame numbering has a gap: 3 missing between 002 and 004 (the tracker goes from 002 straight to 004)",
        "dataset 'd': frame numbering has a gap: 5-6 missing between 004 and 007 (the tracker goes from 004 straight to 007)",
    ]


@pytest.mark.parametrize(
    "T, message",
    [
        ([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 0, 0], [0, 0, 0, 1]], "is singular"),
        ([[float("nan"), 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]], "non-finite"),
        ([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 1, 1]], "last row"),
    ],
)
def test_bad_target_transform_is_rejected_by_the_config(schema, T, message):
    with pytest.raises(ValueError, match=rf"datasets.d.target_transform is not an invertible affine.*{message}"):
        tconfig.validate({"datasets": {"d": {"demo": {}, "target_transform": T}}}, schema)


def test_similarity_transform_is_accepted():
    T = [[0, -1e-3, 0, 5], [1e-3, 0, 0, 0], [0, 0, 1e-3, 0], [0, 0, 0, 1]]  # millimetres, rotated, moved
    assert tconfig.check_transform(T).shape == (4, 4)


def _target_ply(path, n):
    """A valid closed target mesh with ``n`` (4: a tetrahedron, 5: a pyramid) vertices: the start-up checks read targets whole."""
    from transplant.io import write_mesh

    if n == 4:
        V = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])
        F = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    else:
        V = np.array([[0.0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0.5, 0.5, 1]])
        F = np.array([[0, 2, 1], [0, 3, 2], [0, 1, 4], [1, 2, 4], [2, 3, 4], [3, 0, 4]])
    write_mesh(path, V, F)


def _ply(path, n, body=True):
    rows = "".join("0 0 0\n" for _ in range(n)) if body else ""
    path.write_text(f"ply\nformat ascii 1.0\nelement vertex {n}\nproperty float x\nproperty float y\nproperty float z\nend_header\n{rows}")


def test_input_files_are_checked_when_the_workflow_starts(tmp_path, schema):
    import numpy as np

    d = tmp_path / "scans"
    d.mkdir()
    _ply(d / "1.ply", 5)
    np.save(d / "2.npy", np.zeros((7, 6)))
    (d / "3.xyz").write_text("0 0 0\n1 1 1\n")
    _target_ply(tmp_path / "target.ply", 4)
    cfg = tconfig.validate({"datasets": {"d": {"scans": str(d / "{frame}.ply"), "target": str(tmp_path / "target.ply")}}}, schema)
    ds = tconfig.check_inputs(tconfig.resolve_dataset("d", cfg["datasets"]["d"]))
    assert ds.sizes == {"1": 5} and ds.target_vertices == 4
    assert tconfig.inspect_points(d / "2.npy") == 7 and tconfig.inspect_points(d / "3.xyz") == 2
    bad = {
        "empty.ply": (b"", "is empty"),
        "zero.ply": (None, "has 0 points"),
        "garbage.ply": (b"\x00\x01garbage", "not a PLY file"),
        "shape.npy": (None, "shape"),
        "scan.pcd": (b"x", "unsupported format"),
    }
    for name, (content, message) in bad.items():
        path = tmp_path / name
        if name == "zero.ply":
            _ply(path, 0)
        elif name == "shape.npy":
            np.save(path, np.zeros((4, 2)))
        else:
            path.write_bytes(content)
        with pytest.raises(ValueError, match=message) as err:
            tconfig.inspect_points(path)
        assert name in str(err.value)
    (tmp_path / "target.stl").write_text("solid\n")
    with pytest.raises(ValueError, match=r"target .*target.stl: unsupported mesh format '.stl'"):
        tconfig.inspect_mesh(tmp_path / "target.stl", "target")


# --- several targets --------------------------------------------------------------------


def test_single_target_is_named_after_its_file(tmp_path, schema):
    pattern, target = _scans(tmp_path)
    cfg = tconfig.validate({"datasets": {"d": {"scans": pattern, "target": target, "target_transform": [[2, 0, 0, 0], [0, 2, 0, 0], [0, 0, 2, 0], [0, 0, 0, 1]]}}}, schema)
    ds = tconfig.resolve_dataset("d", cfg["datasets"]["d"])
    assert list(ds.targets) == ["target"]
    assert ds.target == target and ds.transform[0][0] == 2


def test_targets_map_gives_one_target_each_in_order(tmp_path, schema):
    pattern, target = _scans(tmp_path)
    _target_ply(tmp_path / "big.ply", 5)
    _target_ply(tmp_path / "target.ply", 4)
    T = [[1, 0, 0, 0.5], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]
    cfg = tconfig.validate({"datasets": {"d": {"scans": pattern, "targets": {
        "small": {"mesh": target}, "big": {"mesh": str(tmp_path / "big.ply"), "target_transform": T}}}}}, schema)
    ds = tconfig.resolve_dataset("d", cfg["datasets"]["d"])
    assert list(ds.targets) == ["small", "big"]
    assert ds.targets["big"].transform == T and ds.targets["small"].transform is None
    for f in ("1", "2", "10"):
        _ply(tmp_path / "scans" / f"scan_{f}.ply", 5)
    tconfig.check_inputs(ds)
    assert (ds.targets["small"].vertices, ds.targets["big"].vertices) == (4, 5)
    # the start-up checks apply to every target, naming its key
    (tmp_path / "big.ply").write_bytes(b"")
    with pytest.raises(ValueError, match=r"dataset 'd': datasets.d.targets.big.mesh .*big.ply is empty"):
        tconfig.check_inputs(ds)
    cfg = tconfig.validate({"datasets": {"d": {"scans": pattern, "targets": {"gone": {"mesh": str(tmp_path / "gone.obj")}}}}}, schema)
    with pytest.raises(ValueError, match=r"datasets.d.targets.gone.mesh file .*gone.obj.* not found"):
        tconfig.resolve_dataset("d", cfg["datasets"]["d"])


@pytest.mark.parametrize(
    "entry, message",
    [
        ({"targets": {"../up": {"mesh": "t.ply"}}}, r"datasets.d.targets: target name '../up' is not a safe directory name"),
        ({"targets": {".hidden": {"mesh": "t.ply"}}}, r"target name '.hidden' is not a safe directory name"),
        ({"targets": {"track": {"mesh": "t.ply"}}}, r"target name 'track' is taken by the dataset's own results folders"),
        ({"targets": {"source": {"mesh": "t.ply"}}}, r"target name 'source' is taken"),
        ({"targets": {"a": {"mesh": "t.ply", "target_transform": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 0, 0], [0, 0, 0, 1]]}}},
         r"datasets.d.targets.a.target_transform is not an invertible affine.*singular"),
        ({"targets": {"a": {"mesh": "t.ply"}}, "target": "t.ply"}, r"gives both 'targets:' and 'target:'"),
        ({"targets": {"a": {}}}, r"'mesh' is a required property"),
        ({"targets": {"a": {"mesh": "t.ply", "scale": 2}}}, r"unknown config key 'scale' in datasets.d.targets.a"),
        ({}, r"has no 'target:' or 'targets:'"),
    ],
)
def test_bad_targets_are_rejected(schema, entry, message):
    with pytest.raises(ValueError, match=message):
        tconfig.validate({"datasets": {"d": {"scans": "s/{frame}.ply", **entry}}}, schema)


def test_single_target_with_an_unsafe_file_stem_asks_for_targets(tmp_path, schema):
    pattern, _ = _scans(tmp_path)
    (tmp_path / "data.ply").write_text("x")
    cfg = tconfig.validate({"datasets": {"d": {"scans": pattern, "target": str(tmp_path / "data.ply")}}}, schema)
    with pytest.raises(ValueError, match=r"datasets.d.target \(a single target is named after its file\): target name 'data' is taken"):
        tconfig.resolve_dataset("d", cfg["datasets"]["d"])


def test_demo_extra_targets(schema):
    cfg = tconfig.validate({"datasets": {"d": {"demo": {"extra_targets": {"dense": 6.0}}}}}, schema)
    ds = tconfig.resolve_dataset("d", cfg["datasets"]["d"])
    assert {n: t.mesh for n, t in ds.targets.items()} == {"target": "results/d/data/target.ply", "dense": "results/d/data/targets/dense/target.ply"}
    assert ds.targets["dense"].truth_dir == "results/d/data/targets/dense"
    with pytest.raises(ValueError, match=r"'target' is the demo's first target"):
        tconfig.validate({"datasets": {"d": {"demo": {"extra_targets": {"target": 6.0}}}}}, schema)
    with pytest.raises(ValueError, match=r"a demo dataset generates its targets"):
        tconfig.validate({"datasets": {"d": {"demo": {}, "targets": {"a": {"mesh": "t.ply"}}}}}, schema)
    with pytest.raises(ValueError, match=r"demo.extra_targets.dense has bad value -1"):
        tconfig.validate({"datasets": {"d": {"demo": {"extra_targets": {"dense": -1}}}}}, schema)


def test_export_settings_have_defaults_and_are_checked(schema):
    cfg = tconfig.validate({"datasets": {"d": {"demo": {}}}}, schema)
    assert cfg["export"] == {"fps": 25.0, "up_axis": "Y", "meters_per_unit": 1.0, "formats": ["obj", "pc2", "mdd", "usd", "glb"],
                             "start_frame": 0.0, "pca_components": 16, "pca_rms_tolerance": None}
    for section, message in (
        ({"formats": ["obj", "fbx"]}, r"config key export.formats.1 has bad value 'fbx'"),
        ({"fps": 0}, r"config key export.fps has bad value 0"),
        ({"up_axis": "X"}, r"config key export.up_axis has bad value 'X'"),
        ({"formats": []}, r"config key export.formats has bad value \[\]"),
    ):
        with pytest.raises(ValueError, match=message):
            tconfig.validate({"datasets": {"d": {"demo": {}}}, "export": section}, schema)


def test_a_seam_split_target_is_a_warning_when_the_workflow_starts(tmp_path, schema):
    import trimesh

    from transplant.io import write_mesh

    pattern, _ = _scans(tmp_path)
    s = trimesh.creation.icosphere(2)
    V = np.vstack([s.vertices, s.vertices[:1]])  # vertex 0 doubled: the mesh is split there
    F = np.asarray(s.faces).copy()
    k = np.flatnonzero((F == 0).any(axis=1))[0]
    F[k][F[k] == 0] = len(V) - 1
    write_mesh(tmp_path / "seam.ply", V, F)
    for f in ("1", "2", "10"):
        _ply(tmp_path / "scans" / f"scan_{f}.ply", 5)
    cfg = tconfig.validate({"datasets": {"d": {"scans": pattern, "target": str(tmp_path / "seam.ply")}}}, schema)
    ds = tconfig.check_inputs(tconfig.resolve_dataset("d", cfg["datasets"]["d"]))
    assert any("split along seams" in w and "seam.ply" in w for w in ds.warnings)


def test_landmarks_reach_the_target_and_bad_ones_are_rejected(tmp_path, schema):
    pattern, target = _scans(tmp_path)
    lms = [[12, 3], [[0.0, 1.0, 2.0], [0.5, 0.5, 0.5]]]
    cfg = tconfig.validate({"datasets": {"d": {"scans": pattern, "targets": {"t": {"mesh": target, "landmarks": lms}}}}}, schema)
    assert tconfig.resolve_dataset("d", cfg["datasets"]["d"]).targets["t"].landmarks == lms
    cfg = tconfig.validate({"datasets": {"d": {"scans": pattern, "target": target, "landmarks": lms}}}, schema)
    assert tconfig.resolve_dataset("d", cfg["datasets"]["d"]).first_target.landmarks == lms
    for bad in ([[1, 2, 3]], [[1, [0.0, 1.0]]], [[-1, 2]]):
        with pytest.raises(ValueError, match="landmarks"):
            tconfig.validate({"datasets": {"d": {"scans": pattern, "target": target, "landmarks": bad}}}, schema)
