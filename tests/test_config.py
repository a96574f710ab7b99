import re
import subprocess
from pathlib import Path

import numpy as np
import pytest
import yaml

from transplant.cli import config as tconfig

SCHEMA = Path(__file__).resolve().parents[1] / "workflow" / "schemas" / "config.schema.yaml"


@pytest.fixture
def schema():
    return SCHEMA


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

    walk(tconfig.load_schema(schema), "")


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
    from transplant.io.meshio import write_mesh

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
        "scan.pcd": (b"x", "has no .POINTS n. line in its header"),
        "scan.abc": (b"x", "unsupported format"),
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
    (tmp_path / "target.fbx").write_text("Kaydara\n")
    with pytest.raises(ValueError, match=r"target .*target.fbx: unsupported mesh format '.fbx'"):
        tconfig.inspect_mesh(tmp_path / "target.fbx", "target")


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


def test_a_seam_split_target_is_welded_when_the_workflow_starts(tmp_path, schema):
    import trimesh

    from transplant.io.meshio import write_mesh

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
    # the jobs compute on the welded mesh (transplant.io.asset), so the seam is no warning
    assert not any("split along seams" in w for w in ds.warnings), ds.warnings


# --- hostile and careless input (issue: frame names, YAML, messages, transforms, targets) ----------------


@pytest.mark.parametrize(
    "frame, why",
    [("..", "starts with '.'"), (".", "starts with '.'"), ("{x}", "holds '{'"), ("-rf", "starts with '-'"),
     ("--target=evil", "starts with '-'"), ("a" * 101, "is 101 bytes long"), ("a\nb", r"holds '\n'")],
)
def test_frame_names_are_checked_like_dataset_names(tmp_path, frame, why):
    d = tmp_path / "scans"
    d.mkdir()
    (d / "f_a.ply").write_text("x")
    (d / f"f_{frame}.ply").write_text("x")
    with pytest.raises(ValueError, match=r"has the frame name .* which cannot name a frame: it " + re.escape(why)) as err:
        tconfig.discover_frames(str(d / "f_{frame}.ply"))
    assert "rename the file" in str(err.value) and len(str(err.value)) < 700


def test_a_long_frame_name_keeps_chunk_folders_short():
    frame = "a" * tconfig.MAX_FRAME_BYTES
    tconfig.check_frame_name(frame)
    assert len(f"{frame}-{frame}".encode()) < 255
    with pytest.raises(ValueError, match="bytes long"):
        tconfig.check_frame_name("é" * 51)  # 102 bytes


def test_config_files_read_yaml_1_2_scalars(tmp_path):
    from transplant.cli import configfile

    path = tmp_path / "my.yaml"
    path.write_text("datasets:\n  d:\n    reference_frame: 010\ntrack: {tolerance: 1e-300, alpha: 2}\nregister: {final_warp: yes}\n")
    data = configfile.load_file(path)
    assert data["datasets"]["d"]["reference_frame"] == "010"  # not the octal 8
    assert data["track"] == {"tolerance": 1e-300, "alpha": 2}
    assert data["register"]["final_warp"] == "yes"  # YAML 1.2: only true/false are booleans


def test_a_zero_padded_reference_frame_selects_that_frame(tmp_path, schema):
    pattern, target = _scans(tmp_path, names=("008", "009", "010"))
    from transplant.cli import configfile

    ds = configfile.load_text(f"scans: '{pattern}'\ntarget: '{target}'\nreference_frame: 010\n")
    cfg = tconfig.validate({"datasets": {"d": ds}}, schema)
    assert tconfig.resolve_dataset("d", cfg["datasets"]["d"]).reference == "010"
    cfg = tconfig.validate({"datasets": {"d": {**ds, "reference_frame": 8}}}, schema)
    with pytest.raises(ValueError, match=r"reference_frame '8' is not a frame \(did you mean '008'"):
        tconfig.resolve_dataset("d", cfg["datasets"]["d"])


def test_a_leading_zero_number_in_a_numeric_key_says_why(schema):
    with pytest.raises(ValueError, match=r"track.alpha has bad value '010' \(a number with a leading zero is read as text"):
        tconfig.validate({"datasets": {"d": {"demo": {}}}, "track": {"alpha": "010"}}, schema)


def test_garbage_yaml_names_the_line(tmp_path):
    from transplant.cli import configfile

    path = tmp_path / "bad.yaml"
    path.write_text("datasets:\n  d:\n    scans: 'x/{frame}.ply'\n   target: t.ply\n")
    with pytest.raises(ValueError, match=r"config file .*bad.yaml is not valid YAML at line 4, column 4"):
        configfile.load_file(path)


def test_a_yaml_alias_bomb_is_refused_at_once(tmp_path, schema):
    import time

    from transplant.cli import configfile

    text = "a0: &a0 [1, 1, 1, 1, 1, 1, 1, 1, 1, 1]\n"
    text += "".join(f"a{i}: &a{i} [{', '.join([f'*a{i - 1}'] * 10)}]\n" for i in range(1, 10))
    text += "track: {alpha: *a9}\n"  # 557 bytes, 10^10 values expanded
    (tmp_path / "bomb.yaml").write_text(text)
    t = time.perf_counter()
    with pytest.raises(ValueError, match=r"bomb.yaml: it expands to more than 100000 values"):
        configfile.load_file(tmp_path / "bomb.yaml")
    with pytest.raises(ValueError, match=r"refers to a value that contains it"):
        configfile.load_text("a: &a [*a]")
    assert time.perf_counter() - t < 1.0


def test_validation_messages_are_bounded(schema):
    big = list(range(50_000))
    with pytest.raises(ValueError) as err:
        tconfig.validate({"datasets": {"d": {"demo": {}}}, "track": {"alpha": big, "max_iterations": big}}, schema)
    text = str(err.value)
    assert "track.alpha has bad value [0, 1, 2, 3, 4, 5, ...]" in text and len(text) < 1000
    with pytest.raises(ValueError) as err:
        tconfig.validate({"datasets": {f"d{i}": {"demo": {"n_frames": 0}} for i in range(100)}}, schema)
    assert "... and 80 more problems" in str(err.value) and len(str(err.value)) < 5000


@pytest.mark.parametrize("value", [0, -3, 2.5, "two"])
def test_frames_per_job_names_the_allowed_values(schema, value):
    with pytest.raises(ValueError, match=rf"track.frames_per_job has bad value {value!r}; allowed: a whole number >= 1, or 'auto'"):
        tconfig.validate({"datasets": {"d": {"demo": {}}}, "track": {"frames_per_job": value}}, schema)


def test_a_non_uniform_scale_is_refused_and_a_mirror_is_split_off(schema):
    S = [[1, 0, 0, 0], [0, 2, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]
    with pytest.raises(ValueError, match=r"datasets.d.target_transform scales the target's axes differently"):
        tconfig.validate({"datasets": {"d": {"demo": {}, "target_transform": S}}}, schema)
    M = [[0, -1, 0, 3], [-1, 0, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]  # a reflection (det -1) and a shift
    tconfig.validate({"datasets": {"d": {"demo": {}, "target_transform": M}}}, schema)
    T, mirrored = tconfig.split_mirror(M)
    assert mirrored and np.linalg.det(T[:3, :3]) > 0
    x = np.array([0.3, -0.2, 0.5, 1.0])
    assert np.allclose(T @ (np.diag([-1, 1, 1, 1]) @ x), np.asarray(M) @ x)  # the mirrored target, then T', is M
    assert not tconfig.split_mirror(np.eye(4))[1]


def _targets_cfg(tmp_path, schema, V, F, name="target.obj"):
    from transplant.io.meshio import write_mesh

    tmp_path.mkdir(exist_ok=True)
    pattern, _ = _scans(tmp_path)
    for f in ("1", "2", "10"):
        _ply(tmp_path / "scans" / f"scan_{f}.ply", 5)
    write_mesh(tmp_path / name, np.asarray(V, float), np.asarray(F))
    cfg = tconfig.validate({"datasets": {"d": {"scans": pattern, "target": str(tmp_path / name)}}}, schema)
    return tconfig.resolve_dataset("d", cfg["datasets"]["d"])


def test_tiny_far_off_and_flat_targets_stop_the_start(tmp_path, schema):
    tetra_V = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])
    tetra_F = [[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]]
    ds = _targets_cfg(tmp_path / "a", schema, tetra_V[:3], [[0, 2, 1]])
    with pytest.raises(ValueError, match=r"dataset 'd': target: target .*target.obj has 1 triangle\(s\); a target needs"):
        tconfig.check_inputs(ds)
    ds = _targets_cfg(tmp_path / "b", schema, tetra_V * 1e20, tetra_F)
    with pytest.raises(ValueError, match=r"coordinates of magnitude 1e\+20 .* rescale the mesh"):
        tconfig.check_inputs(ds)
    grid = np.array([[x, y, 0.0] for y in range(3) for x in range(3)])
    quads = [[0, 1, 4], [0, 4, 3], [1, 2, 5], [1, 5, 4], [3, 4, 7], [3, 7, 6], [4, 5, 8], [4, 8, 7]]
    ds = _targets_cfg(tmp_path / "c", schema, grid, quads)
    with pytest.raises(ValueError, match=r"target .*target.obj is flat: all its vertices lie in one plane"):
        tconfig.check_inputs(ds)


def test_a_quad_target_is_a_warning_naming_the_file(tmp_path, schema):
    ds = _targets_cfg(tmp_path, schema, np.eye(3), [[0, 1, 2]])  # replaced below by a quad pyramid
    (tmp_path / "target.obj").write_text(
        "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 0.5 0.5 1\nf 1 4 3 2\nf 1 2 5\nf 2 3 5\nf 3 4 5\nf 4 1 5\n")
    tconfig.check_inputs(ds)
    assert any("target.obj holds quads or polygons of more than 3 sides (5 faces read as 6 triangles)" in w for w in ds.warnings)


def test_ply_headers_a_comment_and_a_long_header(tmp_path):
    path = tmp_path / "s.ply"
    path.write_text("ply\nformat ascii 1.0\ncomment element vertex 7\nelement vertex 300\nproperty float x\n"
                    "property float y\nproperty float z\nend_header\n" + "0 0 0\n" * 300)
    assert tconfig.inspect_points(path) == 300
    long = "".join(f"comment {'x' * 70}\n" for _ in range(120))  # an 8.5 KB header, under the readers' 64 KB
    path.write_text(f"ply\nformat ascii 1.0\n{long}element vertex 2\nproperty float x\nproperty float y\nproperty float z\nend_header\n0 0 0\n1 1 1\n")
    assert tconfig.inspect_points(path) == 2
    path.write_text("ply\nformat ascii 1.0\n" + "comment x\n" * 7000 + "element vertex 2\nend_header\n")
    with pytest.raises(ValueError, match=r"no 'end_header' in its first 64 KB"):
        tconfig.inspect_points(path)


@pytest.mark.parametrize(
    "rows, message",
    # a header line or commas make it a CloudCompare ASCII export (transplant.io.capture.read_ascii), checked as the job reads it
    [("0,0,0\n1,1,1\n", r"s\.xyz: has no header line; export it with CloudCompare's 'columns title' header"),
     ("0 0 0 1\n1 1 1 1\n", r"line 1 has 4 columns; an XYZ scan has 3 \(x y z\) or 6"),
     ("a b c\n0 0 0\n", r"s\.xyz: has no X, Y and Z columns in its header 'a b c'")],
)
def test_xyz_columns_are_checked_at_start(tmp_path, rows, message):
    (tmp_path / "s.xyz").write_text(rows)
    with pytest.raises(ValueError, match=message):
        tconfig.inspect_points(tmp_path / "s.xyz")
    (tmp_path / "ok.xyz").write_text("# x y z\n0 0 0\n1 1 1 # a comment\n")
    assert tconfig.inspect_points(tmp_path / "ok.xyz") == 2


def test_an_unmatched_pattern_names_the_folder_it_searched(tmp_path):
    (tmp_path / "scans").mkdir()
    with pytest.raises(ValueError, match=rf"matched no files \(searched {tmp_path / 'scans'}\)"):
        tconfig.discover_frames(str(tmp_path / "scans" / "{frame}.ply"))


def _without_override(code: str, cwd) -> subprocess.CompletedProcess:
    """Run python ``code`` as a user who cannot bypass file permissions, or skip.

    As root, the process keeps its user (so it still reads the checkout and its
    virtualenv, which may lie in a folder only root can enter) but loses the
    capabilities that override permission bits (``CAP_DAC_OVERRIDE``,
    ``CAP_DAC_READ_SEARCH``): a file or folder with mode 000 is then closed to
    it as to any other user.
    """
    import os
    import shutil
    import sys

    if os.geteuid() != 0:
        return subprocess.run([sys.executable, "-c", code], cwd=cwd, capture_output=True, text=True)
    if not shutil.which("setpriv"):
        pytest.skip("needs setpriv (util-linux) to drop the capabilities that bypass file permissions")
    caps = "-dac_override,-dac_read_search"
    return subprocess.run(["setpriv", f"--bounding-set={caps}", f"--inh-caps={caps}", sys.executable, "-c", code],
                          cwd=cwd, capture_output=True, text=True)


def test_unreadable_inputs_are_named_for_a_user_without_access(tmp_path_factory):
    import os
    import tempfile

    base = Path(tempfile.mkdtemp(prefix="perm-", dir="/tmp"))
    os.chmod(base, 0o755)
    (base / "scans").mkdir()
    for f in ("1", "2"):
        _ply(base / "scans" / f"{f}.ply", 5)
    _target_ply(base / "target.ply", 4)
    (base / "hidden").mkdir()
    _ply(base / "hidden" / "1.ply", 5)
    for p in base.rglob("*"):
        os.chmod(p, 0o755 if p.is_dir() else 0o644)
    os.chmod(base / "scans" / "2.ply", 0o000)
    os.chmod(base / "hidden", 0o000)
    code = (
        "import sys\nfrom transplant.cli import config as c\n"
        "cfg = {{'datasets': {{'d': {{'scans': {scans!r}, 'target': 'target.ply'}}}}}}\n"
        "try:\n    c.load(cfg, {schema!r})\nexcept ValueError as e:\n    print(e)\n"
    )
    schema = str(SCHEMA)
    out = _without_override(code.format(scans="scans/{frame}.ply", schema=schema), base)
    assert "scan scans/2.ply cannot be read (Permission denied); make it readable" in out.stdout, out.stdout + out.stderr
    out = _without_override(code.format(scans="hidden/{frame}.ply", schema=schema), base)
    assert f"scans folder {base / 'hidden'} cannot be read (permission denied)" in out.stdout, out.stdout + out.stderr
    os.chmod(base / "scans" / "2.ply", 0o644)
    os.chmod(base / "target.ply", 0o000)
    out = _without_override(code.format(scans="scans/{frame}.ply", schema=schema), base)
    assert "target target.ply cannot be read (Permission denied)" in out.stdout, out.stdout + out.stderr
    os.chmod(base / "hidden", 0o755)
    import shutil

    shutil.rmtree(base)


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


def test_parallel_jobs_splits_the_fan_out_stages_but_not_the_tracking_chain():
    frames = [f"{i:05d}" for i in range(10000)]

    def jobs(stage, n):
        return len(tconfig.chunks(frames, tconfig.frames_per_job("auto", len(frames), stage, jobs=n), chained=stage == "track"))

    assert [jobs(s, 4) for s in ("hrbf", "retarget", "transplant", "track")] == [4, 4, 4, 4]
    assert [jobs(s, 100) for s in ("hrbf", "retarget", "transplant", "track")] == [100, 10, 100, 4]
    assert jobs("transplant", 10000) == 500  # never below 20 frames a job
    assert tconfig.frames_per_job(7, len(frames), "hrbf", jobs=100) == 7  # a number is used as it is


def test_parallel_jobs_is_checked(schema):
    with pytest.raises(ValueError, match=r"parallel_jobs has bad value 0; allowed: a whole number >= 1"):
        tconfig.validate({"datasets": {"d": {"demo": {}}}, "parallel_jobs": 0}, schema)
