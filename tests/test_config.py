from pathlib import Path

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
                assert "default" in sub or path.startswith("datasets") or key in ("scans", "animation", "demo", "template", "target", "target_transform"), f"{path}.{key} has no default"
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
