"""The curated top-level API (transplant/__init__.py): every name resolves, lazily."""

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

import transplant

REPO = Path(__file__).resolve().parents[1]

#: what `import transplant` must not load: the numerical and geometry libraries and the package's own modules
HEAVY = ("numpy", "scipy", "numba", "trimesh", "igl", "pymeshlab", "matplotlib", "jsonschema", "pandas")


def _run(code):
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    return json.loads(out)


def test_every_public_name_resolves_to_its_module_s_object():
    import importlib

    assert set(transplant.__all__) == {"__version__", *transplant._API}
    for name, module in transplant._API.items():
        value = getattr(transplant, name)
        assert value is getattr(importlib.import_module(f"transplant.{module}"), name), name
        assert value.__doc__, f"transplant.{name} has no docstring"
    assert set(transplant.__all__) <= set(dir(transplant))
    with pytest.raises(AttributeError, match="no attribute 'nothing_here'"):
        transplant.nothing_here  # noqa: B018


def test_import_transplant_loads_no_numerical_library_and_no_submodule():
    loaded = _run("import sys, json, transplant; print(json.dumps(sorted(sys.modules)))")
    assert not [m for m in loaded if m.split(".")[0] in HEAVY]
    # only the package and its lazy-name helper (transplant._util.lazy, standard library only)
    assert [m for m in loaded if m.startswith("transplant")] == ["transplant", "transplant._util", "transplant._util.lazy"]
    # a settings class needs only the settings module
    loaded = _run("import sys, json, transplant; transplant.TrackSettings; print(json.dumps(sorted(sys.modules)))")
    assert not [m for m in loaded if m.split(".")[0] in HEAVY]


def test_register_stays_the_function_after_its_module_is_imported():
    # importing a submodule binds it on the package; `register` must stay the entry point
    got = _run(
        "import json, transplant.registration.register, transplant.transfer.target\n"
        "from transplant.registration.register import surface_distance\n"
        "import transplant\n"
        "print(json.dumps([type(transplant.register).__name__, transplant.register.__module__,\n"
        "                  type(transplant.transfer.target).__name__, transplant.transfer_animation.__module__]))"
    )
    assert got == ["function", "transplant.registration.register", "module", "transplant.transfer.target"]


def test_the_entry_points_are_what_the_cli_commands_run():
    cli = (REPO / "src" / "transplant" / "cli" / "commands.py").read_text()
    for name in ("HRBF", "Tracker", "register", "DeformationTransfer", "TargetTransfer", "bind"):
        assert re.search(rf"from \.+[\w.]+ import .*\b{name}\b", cli), name


def _readme_example():
    text = (REPO / "README.md").read_text()
    section = text.split("## Python API", 1)[1].split("\n## ", 1)[0]
    return re.search(r"```python\n(.*?)```", section, re.S).group(1)


def test_readme_example_uses_only_the_public_api():
    code = _readme_example()
    used = set(re.findall(r"\btp\.(\w+)", code))
    assert used and used <= set(transplant.__all__), used - set(transplant.__all__)


@pytest.mark.slow
def test_readme_example_runs_on_demo_data(tmp_path):
    from transplant.demo.animation import write_demo_dataset
    from transplant.settings import DemoSettings

    write_demo_dataset(tmp_path, settings=DemoSettings(seed=3, n_frames=3, source_vertices=800, target_factor=2.0))
    subprocess.run([sys.executable, "-c", _readme_example()], cwd=tmp_path, check=True, capture_output=True, text=True)
    assert (tmp_path / "export" / "animation.glb").exists()
    assert len(list((tmp_path / "out").glob("*.ply"))) == 3
