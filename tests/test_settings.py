"""The per-stage settings objects are the one source of truth: the config
schema is generated from them, and each stage's entry point takes its
options from its settings object only."""

import dataclasses
import importlib.util
import inspect
import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from transplant import settings

ROOT = Path(__file__).resolve().parents[1]


def test_committed_schema_is_generated_from_the_settings():
    """workflow/schemas/config.schema.yaml is scripts/gen_schema.py's output: the settings classes merged into config.base.yaml."""
    spec = importlib.util.spec_from_file_location("gen_schema", ROOT / "scripts" / "gen_schema.py")
    gen = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(gen)
    committed = (ROOT / "workflow" / "schemas" / "config.schema.yaml").read_text(encoding="utf-8")
    assert committed == gen.schema_text(), "the config schema is out of date: run  .venv/bin/python scripts/gen_schema.py"
    assert gen.main(["--check"]) == 0


def test_config_schema_puts_each_stage_where_its_marker_is():
    schema = yaml.safe_load((ROOT / "workflow" / "schemas" / "config.schema.yaml").read_text())
    dataset = schema["properties"]["datasets"]["additionalProperties"]["properties"]
    for stage, cls in settings.STAGES.items():
        if stage == "capture":  # the keys of each dataset entry itself, between its inputs and reference_frame
            section = {"properties": {k: dataset[k] for k in settings.schema_section(cls)}}
            keys = list(dataset)
            assert keys[keys.index("targets") + 1: keys.index("reference_frame")] == list(settings.schema_section(cls))
        else:
            section = dataset["demo"] if stage == "demo" else schema["properties"][stage]
            assert section["description"] == inspect.getdoc(cls) and section["additionalProperties"] is False
            assert ("default" in section) is (stage != "demo")  # a dataset names its demo; every stage section may be left out
        assert section["properties"] == settings.schema_section(cls)
    assert settings.SETTINGS_MARK not in json.dumps(schema)
    base = {"a": {"$settings": "retarget", "default": {}}, "b": {"x": 1, "$settings": "transplant", "y": 2}}
    out = settings.config_schema(base)
    assert out["a"]["default"] == {} and list(out["a"]["properties"]) == ["frames_per_job"]
    assert list(out["b"]) == ["x", "frames_per_job", "max_iterations", "tolerance", "rotation_steps", "y"]
    assert base["a"] == {"$settings": "retarget", "default": {}}  # the base is not changed
    with pytest.raises(KeyError):
        settings.config_schema({"a": {"$settings": "nope"}})


def test_descriptions_say_what_a_setting_does_not_what_it_measured():
    for cls in settings.STAGES.values():
        for f in dataclasses.fields(cls):
            assert "%" not in f.metadata["description"], f"{cls.stage}.{f.name}: move measurements to docs/measurements.md"


def _algorithms():
    from transplant.io.capture import convert
    from transplant.demo.animation import make_demo, write_demo, write_demo_dataset
    from transplant.transfer.retarget import DeformationTransfer
    from transplant.export.animation import export_animation
    from transplant.implicit.hrbf import HRBF
    from transplant.registration.register import register
    from transplant.tracking.template import build_template
    from transplant.tracking import Tracker
    from transplant.transfer.target import TargetTransfer

    return {
        "demo": [write_demo_dataset, make_demo, write_demo], "hrbf": [HRBF.fit], "template": [build_template], "track": [Tracker],
        "register": [register], "transplant": [TargetTransfer], "retarget": [DeformationTransfer],
        "export": [export_animation], "capture": [convert],
    }


#: stages whose entry points do not take their settings object yet
NO_SETTINGS_PARAMETER: set[str] = set()


@pytest.mark.parametrize("stage", sorted(settings.STAGES))
def test_entry_points_have_no_second_default(stage):
    """The entry point has no parameter named after a setting; the helpers it calls (the demo's) default as the settings do."""
    cls = settings.STAGES[stage]
    entry, *helpers = _algorithms()[stage]
    assert not {f.name for f in dataclasses.fields(cls)} & set(inspect.signature(entry).parameters), entry.__qualname__
    for func in helpers:
        params = inspect.signature(func).parameters
        for f in dataclasses.fields(cls):
            if f.name in params:
                assert params[f.name].default == settings.default_of(f), f"{func.__qualname__}({f.name}=...)"


def test_settings_are_frozen_and_validated():
    s = settings.for_stage("track", {"alpha": 2.0})
    assert s.alpha == 2.0 and s.max_iterations == settings.TrackSettings().max_iterations
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.alpha = 3.0
    with pytest.raises(ValueError, match=r"unknown setting\(s\) 'alhpa' for stage 'track'; known settings: frames_per_job, alpha, .*repair$"):
        settings.for_stage("track", {"alhpa": 1})
    with pytest.raises(ValueError, match=r"setting track.alpha has bad value -1; allowed: a number > 0$"):
        settings.for_stage("track", {"alpha": -1})
    with pytest.raises(ValueError, match=r"setting register.coarse_levels_skip has bad value 'sometimes'; "
                                         r"allowed: a whole number >= 0, or 'auto'"):
        settings.for_stage("register", {"coarse_levels_skip": "sometimes"})
    assert settings.for_stage("hrbf", {"frames_per_job": "auto"}).kwargs() == {
        "normals_k": 12, "voxel": 0.004, "levels": None, "support": 4.0, "ratio": 2.0, "regularization": 1e-6, "solver": "auto",
        "base_spacing": None, "finest_spacing": None}


@pytest.mark.parametrize(
    "cls, kwargs, match",
    [
        (settings.TrackSettings, {"solver": "lu"}, r"track.solver has bad value 'lu'; allowed: one of 'pcg', 'cholesky'"),
        (settings.TrackSettings, {"alpha": float("inf")}, r"track.alpha has bad value inf \(not finite\); allowed: a number > 0"),
        (settings.TrackSettings, {"cg_forcing_min": float("nan")}, r"track.cg_forcing_min has bad value nan \(not finite\)"),
        (settings.TrackSettings, {"max_iterations": np.int64(0)}, r"track.max_iterations has bad value .*0\)?; allowed: a whole number >= 1"),
        (settings.TrackSettings, {"max_iterations": 2.5}, r"track.max_iterations has bad value 2.5"),
        (settings.TrackSettings, {"repair": 1}, r"track.repair has bad value 1; allowed: true or false"),
        (settings.ExportSettings, {"formats": ("pc2", "fbx")}, r"export.formats has bad value \('pc2', 'fbx'\)"),
        (settings.CaptureSettings, {"crop": [[0, 0, float("nan")], [1, 1, 1]]}, r"capture.crop has bad value .* \(not finite\)"),
        (settings.DemoSettings, {"cameras": 4}, r"demo.cameras has bad value 4; allowed: a whole number >= 1 and <= 3"),
    ],
)
def test_settings_objects_check_their_values_when_built(cls, kwargs, match):
    with pytest.raises(ValueError, match=match):
        cls(**kwargs)


def test_settings_objects_take_numpy_scalars_and_tuples():
    s = settings.TrackSettings(max_iterations=np.int64(3), alpha=np.float64(0.5))
    assert s.max_iterations == 3 and s.alpha == 0.5
    assert settings.ExportSettings(formats=("pc2",)).formats == ("pc2",)


@pytest.mark.parametrize("stage", sorted(set(settings.STAGES) - NO_SETTINGS_PARAMETER))
def test_entry_points_take_their_settings_object(stage):
    """Each stage's entry point (the first function listed) has a ``settings`` keyword for its own class (settings.takes_settings)."""
    cls = settings.STAGES[stage]
    for func in _algorithms()[stage][:1]:
        target = func.__init__ if inspect.isclass(func) else func
        assert getattr(target, "settings_class", None) is cls, func.__qualname__
        param = inspect.signature(func).parameters["settings"]
        assert param.kind is inspect.Parameter.KEYWORD_ONLY and param.default is None


#: stage -> (entry point's positional arguments, a keyword option): the call a test makes to see the keyword refused
_KEYWORD_CALLS = {
    "demo": ((None,), "n_frames"), "hrbf": ((None, None), "levels"), "template": ((None, None), "poisson_depth"),
    "track": ((None, None), "alpha"), "register": ((None, None, None, None), "max_steps"),
    "retarget": ((None, None, None), "frames_per_job"), "transplant": ((None, None, None, None), "max_iterations"),
    "export": ((None, None, None), "fps"), "capture": ((None,), "crop"),
}


@pytest.mark.parametrize("stage", sorted(settings.STAGES))
def test_entry_points_refuse_keyword_options(stage):
    """A setting passed as a keyword is refused, naming the settings class to pass instead (before any work is done)."""
    cls = settings.STAGES[stage]
    args, key = _KEYWORD_CALLS[stage]
    with pytest.raises(TypeError, match=rf"takes its options from a transplant.settings.{cls.__name__} only: "
                                        rf"pass settings={cls.__name__}\({key}=...\)"):
        _algorithms()[stage][0](*args, **{key: getattr(cls(), key)})


# --- settings.takes_settings ----------------------------------------------------------


def test_takes_settings_passes_the_object_and_refuses_keyword_options():
    @settings.takes_settings(settings.TransplantSettings)
    def solve(x, *, other=None, settings=None):
        return x, settings, other

    s = settings.TransplantSettings(max_iterations=9, tolerance=1e-6)
    assert solve(1) == (1, settings.TransplantSettings(), None)  # no settings: the class's defaults
    assert solve(1, settings=s, other="o") == (1, s, "o")
    assert solve.settings_class is settings.TransplantSettings
    with pytest.raises(TypeError, match=r"solve takes its options from a transplant.settings.TransplantSettings only: pass "
                                        r"settings=TransplantSettings\(max_iterations=...\) instead of the keyword\(s\) max_iterations, tolerance"):
        solve(1, settings=s, tolerance=0.5, max_iterations=3)
    with pytest.raises(ValueError, match=r"solve: settings must be a transplant.settings.TransplantSettings, got TrackSettings; "
                                         r"build one with TransplantSettings\(...\) or settings.for_stage\('transplant', params\)"):
        solve(1, settings=settings.TrackSettings())


def test_takes_settings_rejects_a_signature_that_disagrees_with_the_class():
    with pytest.raises(TypeError, match=r"cannot take TransplantSettings: rotation_steps, tolerance must be fields of it only"):
        @settings.takes_settings(settings.TransplantSettings)
        def second_default(x, *, rotation_steps=2, tolerance=1e-4, settings=None):
            pass

    with pytest.raises(TypeError, match=r"cannot take RetargetSettings: it needs a keyword-only parameter settings=None"):
        @settings.takes_settings(settings.RetargetSettings)
        def positional(x, settings=None):
            pass

    with pytest.raises(TypeError, match=r"it needs a keyword-only parameter settings=None"):
        @settings.takes_settings(settings.RetargetSettings)
        def missing(x):
            pass


# --- the object gives every option --------------------------------


def _sphere(subdivisions):
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=subdivisions)
    return np.asarray(m.vertices), np.asarray(m.faces)


def test_hrbf_fit_reads_its_settings_object():
    from transplant.implicit.hrbf import HRBF

    V, _ = _sphere(3)
    s = settings.HrbfSettings(voxel=0.1, normals_k=5)  # voxels of 0.1 diagonals average this sphere's points
    X = np.random.default_rng(7).normal(size=(50, 3))
    a = HRBF.fit(V, V, settings=s).value(X)
    b = HRBF.fit(V, V, settings=settings.HrbfSettings(voxel=0.1)).value(X)
    np.testing.assert_array_equal(a, b)  # normals_k is the normal estimation's, not the fit's
    assert not np.array_equal(a, HRBF.fit(V, V).value(X))  # the setting matters here
    fine = HRBF.fit(V, V, settings=settings.HrbfSettings(voxel=None, levels=2, ratio=3.0, finest_spacing=0.2))
    assert [lv.support for lv in fine.levels] == pytest.approx([4.0 * 0.6, 4.0 * 0.2])  # support spacings of h_l = 0.2 * 3**k


def test_tracker_reads_its_settings_object():
    from transplant.tracking import Tracker

    V, F = _sphere(3)

    class Sphere:  # the unit sphere moved along x: exact distances, a complete scan
        spacing, c = 0.05, np.array([0.04, 0.0, 0.0])
        points = V + c

        def evaluate(self, X):
            r = np.linalg.norm(X - self.c, axis=1)
            return r - 1.0, (X - self.c) / r[:, None]

        def nearest_point_distance(self, X):
            return np.abs(np.linalg.norm(X - self.c, axis=1) - 1.0)

    kw = {"coarse": "none", "max_iterations": 2, "coverage": 0.5}
    a = Tracker(V, F, settings=settings.TrackSettings(**kw)).step(Sphere(), V)
    assert a.iterations <= 2 and a.coarse_steps == 0
    assert not np.array_equal(a.V, Tracker(V, F).step(Sphere(), V).V)  # the settings matter here


def test_build_template_reads_its_settings_object():
    from transplant.tracking.template import build_template

    V, _ = _sphere(4)
    a = build_template(V, V, settings=settings.TemplateSettings(target_vertices=300, poisson_depth=6, remesh_iterations=3))
    b = build_template(V, V, settings=settings.TemplateSettings(target_vertices=600, poisson_depth=6, remesh_iterations=3))
    assert abs(len(a.V) - 300) < 60 and abs(len(b.V) - 600) < 120


def test_register_takes_every_option_from_its_settings_object():
    from transplant.registration.register import register

    Vs, Fs = _sphere(2)
    Vt, Ft = _sphere(3)
    Vt = Vt * [1.2, 1.0, 0.9]
    s = settings.RegisterSettings(final_warp=False, n_nodes=30, max_steps=4, w_rot=5.0)
    a = register(Vs, Fs, Vt, Ft, transform=np.eye(4), settings=s)
    b = register(Vs, Fs, Vt, Ft, transform=np.eye(4), settings=dataclasses.replace(s, w_rot=10.0))
    assert len(a.metrics["steps"]) <= 4 and a.metrics["n_nodes"] == 30 and "warp_iterations" not in a.metrics
    assert not np.array_equal(a.V, b.V)  # the settings matter here


def test_retarget_and_transplant_read_their_settings_objects():
    from transplant.transfer.binding import bind
    from transplant.transfer.retarget import DeformationTransfer
    from transplant.transfer.target import TargetTransfer

    V, F = _sphere(2)
    frame = V * [1.3, 1.0, 0.8] + 0.1
    dt = DeformationTransfer(V, F, 1.1 * V, settings=settings.RetargetSettings(frames_per_job=3))  # only the workflow's chunking
    np.testing.assert_array_equal(dt.transfer(frame), DeformationTransfer(V, F, 1.1 * V).transfer(frame))
    VT, FT = _sphere(3)
    b = bind(V, F, VT)
    kw = {"max_iterations": 3, "tolerance": 1e-6, "rotation_steps": 1}
    a = TargetTransfer(VT, FT, b, V, settings=settings.TransplantSettings(**kw)).frame(frame)
    assert a.iterations == 3 and not a.converged
    with pytest.raises(ValueError, match="settings must be a transplant.settings.TransplantSettings"):
        TargetTransfer(VT, FT, b, V, settings=settings.RetargetSettings())


def test_export_settings_object_equals_the_command(tmp_path):
    from transplant.cli import commands as cli
    from transplant.export import animation as export
    from transplant.io.meshio import write_mesh

    V, F = _sphere(1)
    paths = []
    for t in range(3):
        paths.append(tmp_path / "frames" / f"{t}.ply")
        write_mesh(paths[-1], V * (1 + 0.1 * t), F)
    write_mesh(tmp_path / "rest.ply", V, F)
    kw = {"fps": 30.0, "formats": ["pc2", "mdd"], "start_frame": 2.0}
    export.export_animation(tmp_path / "rest.ply", paths, tmp_path / "a", settings=settings.ExportSettings(**kw))
    assert cli.main(["export", "--rest", str(tmp_path / "rest.ply"), "--frames", *map(str, paths), "--out-dir", str(tmp_path / "c"),
                     "--fps", "30", "--formats", "pc2", "mdd", "--start-frame", "2"]) == 0
    for name in ("animation.pc2", "animation.mdd"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "c" / name).read_bytes()
    # the command's options are validated as the settings: a bad value names the key
    assert cli.main(["export", "--rest", str(tmp_path / "rest.ply"), "--frames", *map(str, paths), "--out-dir", str(tmp_path / "d"),
                     "--fps", "0"]) == 2
    assert not (tmp_path / "d").exists()


def test_export_command_options_are_the_settings():
    from transplant.cli import commands as cli

    args = cli.build_parser().parse_args(["export", "--rest", "r.ply", "--frames", "f.ply", "--out-dir", "o"])
    fields = dataclasses.fields(settings.ExportSettings)
    assert settings.ExportSettings(**{f.name: getattr(args, f.name) for f in fields}) == settings.ExportSettings()
    usage = cli.build_parser().parse_args(["export", "--rest", "r", "--frames", "f", "--out-dir", "o", "--up-axis", "Z",
                                           "--formats", "glb", "glb-pca", "--pca-rms-tolerance", "0.01", "--pca-components", "8"])
    assert (usage.up_axis, usage.formats, usage.pca_rms_tolerance, usage.pca_components) == ("Z", ["glb", "glb-pca"], 0.01, 8)


def test_demo_reads_its_settings_object(tmp_path):
    from transplant.demo.animation import write_demo_dataset

    kw = {"n_frames": 2, "source_vertices": 300, "target_factor": 1.5, "cameras": 1, "extra_targets": {"more": 2.0}}
    a = write_demo_dataset(tmp_path / "a", settings=settings.DemoSettings(**kw))
    assert a["n_frames"] == 2 and len(a["cameras"]) == 1
    for rel in ("scans/000.ply", "scans/001.ply", "target.ply", "targets/more/target.ply", "targets/more/target_truth/001.ply"):
        assert (tmp_path / "a" / rel).is_file(), rel
    assert not (tmp_path / "a" / "scans" / "002.ply").exists()
