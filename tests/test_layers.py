"""Import layering of the package: a module imports only from its own layer and the layers below.

The layers are the subpackages of ``src/transplant`` and the module
``settings``, bottom to top (the table in docs/architecture.md). The
package's top level (``__init__.py``, the lazy public API) is above all of
them and imports nothing itself.
"""

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"
PKG = SRC / "transplant"

#: bottom to top
LAYERS = [
    "_util",
    "settings",
    "geometry",
    "io",
    "implicit",
    "deform",
    "tracking",
    "registration",
    "transfer",
    "export",
    "report",
    "demo",
    "cli",
]

#: what importing the package or one of its subpackages must not load
HEAVY = ("numpy", "scipy", "numba", "trimesh", "igl", "pymeshlab", "matplotlib", "jsonschema", "pandas",
         "sksparse", "PIL", "pxr", "pygltflib", "snakemake")

MODULES = sorted(p for p in PKG.rglob("*.py") if p != PKG / "__init__.py")


def _module(path):
    parts = list(path.relative_to(SRC).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _layer(module):
    """Index in LAYERS of a module ``transplant.<layer>...``, None for the top level."""
    parts = module.split(".")
    if len(parts) < 2:
        return None
    return LAYERS.index(parts[1]) if parts[1] in LAYERS else -1


def _imports(path):
    """(line, module) of every import of the package in ``path``, those inside functions included."""
    module = _module(path)
    package = module.split(".") if path.name == "__init__.py" else module.split(".")[:-1]
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target.split(".")[0] != "transplant":
                continue
            for alias in node.names:  # `from . import x` imports the module x
                sub = f"{target}.{alias.name}"
                is_module = (SRC / sub.replace(".", "/")).with_suffix(".py").exists() or (SRC / sub.replace(".", "/")).is_dir()
                yield node.lineno, sub if is_module else target
        elif isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.split(".")[0] == "transplant":
                    yield node.lineno, alias.name


def test_every_module_is_in_a_layer():
    outside = [_module(p) for p in MODULES if _layer(_module(p)) in (None, -1)]
    assert not outside, f"modules in no layer (move them into a subpackage of LAYERS): {outside}"


@pytest.mark.parametrize("path", MODULES, ids=lambda p: _module(p))
def test_no_import_runs_up_a_layer(path):
    module = _module(path)
    own = _layer(module)
    up = []
    for line, imported in _imports(path):
        other = _layer(imported)
        if imported == "transplant" or other is None:
            up.append(f"{module} imports the package's top level (line {line}); import the module instead")
        elif other > own:
            up.append(f"{module} (layer {LAYERS[own]}) imports {imported} (layer {LAYERS[other]}), line {line}")
    assert not up, "\n".join(up)


def test_importing_the_package_and_its_subpackages_loads_no_numerical_library():
    subpackages = sorted(p.parent.name for p in PKG.glob("*/__init__.py"))
    code = ("import sys, json, transplant\n"
            + "".join(f"import transplant.{s}\n" for s in subpackages)
            + "print(json.dumps(sorted(sys.modules)))")
    loaded = json.loads(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout)
    assert not [m for m in loaded if m.split(".")[0] in HEAVY]
    expected = {"transplant", "transplant._util.lazy"} | {f"transplant.{s}" for s in subpackages}
    assert {m for m in loaded if m.split(".")[0] == "transplant"} == expected
