"""The whole workflow gives the same animation for a target in other units and another placement.

One run holds four datasets with the same scans (a small demo): the target
as generated and S(target) for a similarity S, each with the matching
``target_transform`` and each with the automatic pre-alignment. The
transplanted frames of S(target) must be S of those of the target.
"""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from transplant.demo.animation import make_demo, write_demo
from transplant.io.meshio import read_mesh, write_mesh
from transplant.geometry.mesh import bbox_diagonal

REPO = Path(__file__).resolve().parents[1]
SNAKEMAKE = Path(sys.executable).parent / "snakemake"


def _similarity(scale, degrees, t):
    from scipy.spatial.transform import Rotation

    axis = np.array([0.3, 0.5, 0.8]) / np.linalg.norm([0.3, 0.5, 0.8])
    M = np.eye(4)
    M[:3, :3] = scale * Rotation.from_rotvec(np.radians(degrees) * axis).as_matrix()
    M[:3, 3] = t
    return M


@pytest.mark.slow
def test_workflow_is_equivariant_under_similarities_of_the_target(tmp_path):
    d = make_demo(seed=0, n_frames=5, source_vertices=800, target_factor=2.0)
    write_demo(tmp_path / "data", d, cameras=3, noise=0.001, seed=0)
    tgt = read_mesh(tmp_path / "data" / "target.ply")
    size = bbox_diagonal(tgt.V)
    S = _similarity(1000.0, 70.0, 1e4 * 1000.0 * size * np.array([0.6, -0.48, 0.64]))  # mm, turned, far away
    S2 = _similarity(20.0, 0.0, [50.0, -20.0, 10.0])  # other units and placement, same orientation
    apply = lambda M, X: X @ M[:3, :3].T + M[:3, 3]
    write_mesh(tmp_path / "data" / "target_S.ply", apply(S, tgt.V), tgt.F)
    write_mesh(tmp_path / "data" / "target_S2.ply", apply(S2, tgt.V), tgt.F)
    common = {"scans": "data/scans/{frame}.ply", "template": "data/template_true.ply"}
    cfg = {
        "datasets": {
            "given": {**common, "target": "data/target.ply", "target_transform": np.eye(4).tolist()},
            "given_S": {**common, "target": "data/target_S.ply", "target_transform": np.linalg.inv(S).tolist()},
            "auto": {**common, "target": "data/target.ply"},
            "auto_S2": {**common, "target": "data/target_S2.ply"},
        },
        "hrbf": {"frames_per_job": 5},
        "track": {"frames_per_job": 5},
    }
    (tmp_path / "eq.yaml").write_text(yaml.safe_dump(cfg))
    env = dict(os.environ)
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"
    proc = subprocess.run(
        [str(SNAKEMAKE), "-s", str(REPO / "Snakefile"), "--cores", "2", "--configfile", "eq.yaml"],
        cwd=tmp_path, env=env, capture_output=True, text=True,
    )
    assert proc.returncode == 0, proc.stderr[-6000:]
    def transplanted(ds):  # frame -> file; outputs live in per-chunk directories of the dataset's one target
        return {p.stem: p for p in (tmp_path / "results" / ds).glob("*/transplant/*/*.ply")}

    frames = sorted(transplanted("given"))
    assert len(frames) == 5
    for base, moved, M, bound in (("given", "given_S", S, 1e-4), ("auto", "auto_S2", S2, 1e-3)):
        s = np.cbrt(np.linalg.det(M[:3, :3]))
        for f in frames:
            A = read_mesh(transplanted(base)[f]).V
            B = read_mesh(transplanted(moved)[f]).V
            err = np.linalg.norm(B - apply(M, A), axis=1) / (s * size)
            # given transform: every vertex within 1e-4 of the diagonal;
            # automatic pre-alignment: the frame's mean within 0.1%
            assert (err.max() if bound == 1e-4 else err.mean()) <= bound, (base, moved, f, err.max(), err.mean())
