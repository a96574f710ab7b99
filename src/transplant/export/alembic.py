"""Alembic (``.abc``) export through Blender.

No well-kept Alembic writer installs from PyPI on its own; Blender's
exporter is the reference most pipelines read. :func:`write_abc` runs
``_blender_alembic.py`` (beside this module) in Blender: in this
interpreter's ``bpy`` module when it is installed (``pip install
bpy==4.2.0`` builds exist for CPython 3.11 on x86-64 Linux; about 520 MB),
else with a ``blender`` executable on ``PATH`` that was built with
Alembic (Debian 12's ``blender`` 3.4 was not: the script then stops with
that message). The project's set-up installs ``bpy``. The animated mesh
is the rest OBJ played by a Mesh Cache modifier from a PC2 file, so the
vertex order, faces and UVs of ``rest.obj`` are what the ``.abc`` holds
(Alembic has no materials: the texture stays with ``rest.obj``, glb and
USD).
"""

from __future__ import annotations

import importlib.util
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

#: the Blender-side script
SCRIPT = Path(__file__).with_name("_blender_alembic.py")

__all__ = ["blender_command", "write_abc"]


def blender_command() -> list[str]:
    """The command that runs :data:`SCRIPT` in Blender: ``bpy`` in this interpreter, else the ``blender`` executable.

    Returns
    -------
    list of str
        The argument vector up to the script's own arguments.

    Raises
    ------
    RuntimeError
        Neither is installed; the message says how to install one.
    """
    spec = importlib.util.find_spec("bpy")
    if spec is not None and spec.origin not in (None, "namespace"):  # a module, not a folder named bpy on the path
        return [sys.executable, str(SCRIPT)]
    exe = shutil.which("blender")
    if exe:
        return [exe, "-b", "--factory-startup", "--python-exit-code", "1", "--python", str(SCRIPT), "--"]
    raise RuntimeError(
        "the abc export format needs Blender with Alembic: the bpy module (pip install bpy==4.2.0, CPython 3.11; "
        "make setup installs it) or a blender executable built with Alembic on PATH, or leave abc out of export.formats"
    )


def write_abc(
    path: str | os.PathLike,
    rest,
    frames: np.ndarray,
    *,
    fps: float,
    start_frame: int = 0,
    up_axis: str = "Y",
    check: str | os.PathLike | None = None,
    timeout: float = 3600.0,
) -> None:
    """Write an animation as an Alembic file through Blender.

    Parameters
    ----------
    path : path-like
        The ``.abc`` file to write.
    rest : transplant.io.asset.Asset
        The rest mesh with its UVs and material, in the vertex order
        ``frames`` follows (written for Blender as ``rest.obj`` by
        :func:`transplant.export.animation.write_rest_obj`).
    frames : (n_frames, n_vertices, 3) float
        Vertex positions per frame.
    fps : float
        Frame rate of the scene.
    start_frame : int
        Scene frame of the first frame.
    up_axis : {'Y', 'Z'}
        Up axis of the data; the file is Y up (Alembic's convention), so
        Y-up data is written unchanged.
    check : path-like, optional
        Also import the written file back in the same Blender run and save
        the world-space vertices of the re-import and of the animated rest
        mesh per frame to this ``.npz`` (arrays ``abc_k``, ``cache_k``).
    timeout : float
        Seconds Blender may take.

    Raises
    ------
    ValueError
        ``frames`` is not (n_frames, n_vertices, 3) for the rest mesh's
        vertices.
    RuntimeError
        Blender is missing, fails, or writes no file (its output's last
        lines are in the message).
    """
    from ..io.meshio import atomic_path
    from .animation import write_pc2, write_rest_obj

    frames = np.asarray(frames, dtype=np.float64)
    n = len(rest.V)
    if frames.ndim != 3 or frames.shape[1:] != (n, 3) or len(frames) == 0:
        raise ValueError(f"frames of {frames.shape[1] if frames.ndim == 3 else '?'} vertices do not fit the rest mesh of {n}: "
                         f"give an array (n_frames, {n}, 3); got shape {frames.shape}")
    path = Path(path)
    # the output replaces path only when Blender succeeded (atomic_path: a planted link, a full disk)
    with atomic_path(path) as tmp_abc, tempfile.TemporaryDirectory(dir=path.parent, prefix=".abc-") as tmp:
        obj, pc2, out = Path(tmp) / "rest.obj", Path(tmp) / "animation.pc2", Path(tmp_abc)
        write_rest_obj(obj, rest)
        write_pc2(pc2, frames)  # sample k at Mesh Cache frame start + k
        cmd = [*blender_command(), str(obj), str(pc2), str(out), repr(float(fps)), str(int(start_frame)),
               str(len(frames)), up_axis]
        if check is not None:
            cmd.append(str(Path(check).resolve()))
        try:
            run = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
        except subprocess.TimeoutExpired:
            raise RuntimeError(f"Blender did not finish writing {path} within {timeout:.0f} s") from None
        if run.returncode != 0 or not out.is_file() or out.stat().st_size == 0:
            tail = "\n".join((run.stdout + run.stderr).strip().splitlines()[-12:])
            raise RuntimeError(f"Blender could not write {path} (exit {run.returncode}):\n{tail}")
