"""The transfer's set-up job and chunk jobs from the command line (``transplant transfer-setup``, ``transplant transplant --setup``)."""

import numpy as np
import pytest

from transplant.transfer.binding import bind
from transplant.demo.animation import make_demo
from transplant.io.meshio import read_mesh
from transplant.geometry.mesh import bbox_diagonal


@pytest.fixture(scope="module")
def small():
    d = make_demo(seed=2, n_frames=4, source_vertices=300)
    MR = d.true_correspondence()
    return d, MR, bind(MR, d.source_faces, d.target_rest)


def test_cli_setup_job_and_chunk_jobs_give_the_frames_of_one_job(small, tmp_path):
    """`transplant transfer-setup` once, then two chunk jobs reading it: the frames of one job that sets up itself."""
    from transplant.cli import commands as cli
    from transplant.io.meshio import write_mesh

    d, MR, b = small
    write_mesh(tmp_path / "target.ply", d.target_rest, d.target_faces)
    write_mesh(tmp_path / "registered.ply", MR, d.source_faces)
    b.save(tmp_path / "binding.npz")
    frames = []
    for i, f in enumerate(d.source_frames - d.source_frames[0] + MR):
        frames.append(tmp_path / f"{i}.ply")
        write_mesh(frames[-1], f, d.source_faces)
    common = [f"--target={tmp_path / 'target.ply'}", f"--binding={tmp_path / 'binding.npz'}"]
    assert cli.main(["transfer-setup", *common, f"--out={tmp_path / 'transfer.npz'}"]) == 0

    def job(out, chunk, *extra):
        return cli.main(["transplant", *common, f"--registered={tmp_path / 'registered.ply'}", *extra,
                         *(f"--input={f}" for f in chunk), *(f"--out={tmp_path / out / f.name}" for f in chunk)])

    assert job("one", frames) == 0
    assert job("chunks", frames[:2], f"--setup={tmp_path / 'transfer.npz'}") == 0
    assert job("chunks", frames[2:], f"--setup={tmp_path / 'transfer.npz'}") == 0
    for f in frames[:2]:  # the first chunk starts as the single job does
        assert (tmp_path / "one" / f.name).read_bytes() == (tmp_path / "chunks" / f.name).read_bytes()
    for f in frames[2:]:  # the second starts from R = I instead of the previous frame: within the tolerance
        a, c = read_mesh(tmp_path / "one" / f.name).V, read_mesh(tmp_path / "chunks" / f.name).V
        assert np.abs(a - c).max() <= 1e-3 * bbox_diagonal(d.target_rest)
