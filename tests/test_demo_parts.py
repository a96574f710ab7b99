"""Tests of transplant.demo.parts: the dissimilar demo pair (horse-like onto elephant-like) with truth."""

import numpy as np
import pytest
import trimesh

from transplant.demo.parts import Bone, Gait, Skeleton, make_parts_demo, part_of, quadruped, without
from transplant.geometry.mesh import bbox_diagonal


@pytest.fixture(scope="module")
def pair():
    return make_parts_demo(n_frames=6, source_vertices=1200, target_vertices=2000, resolution=50)


def test_meshes_closed_and_of_the_requested_size(pair):
    for V, F, n in ((pair.source_frames[0], pair.source_faces, 1200), (pair.target_rest, pair.target_faces, 2000)):
        m = trimesh.Trimesh(V, F, process=False)
        assert m.is_watertight and m.is_winding_consistent and m.euler_number == 2
        assert m.volume > 0  # outward
        assert 0.8 * n <= len(V) <= 1.2 * n


def test_truth_is_the_same_walk_on_the_target_skeleton(pair):
    d = pair
    np.testing.assert_array_equal(d.target_frames[0], d.target_rest)
    # frame 0 is the rest pose of both; later frames move the legs, not the trunk relative to the head
    diag = bbox_diagonal(d.target_rest)
    move = np.linalg.norm(d.target_frames[-1] - d.target_rest, axis=1)
    legs = np.array(["leg_fl" in p for p in d.target_parts])
    assert move[legs].max() > 0.05 * diag
    # the trunk is rigid with the head: its pairwise distances are kept (the walk turns it, does not bend it)
    trunk = d.unmatched_target_vertices()
    A, B = d.target_rest[trunk], d.target_frames[-1][trunk]
    DA = np.linalg.norm(A[:, None] - A[None], axis=2)
    DB = np.linalg.norm(B[:, None] - B[None], axis=2)
    assert np.abs(DA - DB).max() < 1e-9 * diag
    # skinning weights are convex
    for W in (d.source_weights, d.target_weights):
        assert (W >= 0).all() and np.allclose(W.sum(axis=1), 1.0)


def test_parts_the_source_lacks(pair):
    d = pair
    assert {p for ps in d.source_parts for p in ps} == {"body", "head", "tail", "leg_fl", "leg_fr", "leg_bl", "leg_br"}
    trunk = d.unmatched_target_vertices()
    assert len(trunk) > 30
    assert all(d.target_parts[i] == {"trunk"} for i in trunk)
    assert part_of("neck") == "head" and part_of("leg_fl_upper") == "leg_fl" and part_of("trunk_2") == "trunk"


def test_other_proportions():
    h, e = quadruped("horse"), quadruped("elephant")
    leg = lambda s: sum(np.linalg.norm(np.subtract(b.a, b.b)) for b in s.bones if b.name.startswith("leg_fl"))  # noqa: E731
    assert leg(e) < 0.75 * leg(h)
    assert not any(b.name.startswith("trunk") for b in h.bones)
    assert len(without(e, "trunk").bones) == len(e.bones) - 4


def test_errors():
    with pytest.raises(ValueError, match="kind"):
        quadruped("dog")
    with pytest.raises(ValueError, match="unique"):
        Skeleton((Bone("a", -1, (0, 0, 0), (1, 0, 0), 0.1, 0.1), Bone("a", 0, (1, 0, 0), (2, 0, 0), 0.1, 0.1)))
    with pytest.raises(ValueError, match="parent"):
        Skeleton((Bone("a", 0, (0, 0, 0), (1, 0, 0), 0.1, 0.1),))
    with pytest.raises(ValueError, match="radii"):
        Skeleton((Bone("a", -1, (0, 0, 0), (1, 0, 0), 0.0, 0.1),))
    with pytest.raises(ValueError, match="no part"):
        without(quadruped("horse"), "trunk")
    with pytest.raises(ValueError, match="hangs from"):
        without(quadruped("elephant"), "head")
    with pytest.raises(ValueError, match="n_frames"):
        make_parts_demo(n_frames=0)
    with pytest.raises(ValueError, match="at least 300"):
        make_parts_demo(source_vertices=100)
    with pytest.raises(ValueError, match="resolution"):
        make_parts_demo(resolution=10)
    assert Gait().rotations(0.0)["neck"] == pytest.approx(np.eye(3))


@pytest.mark.slow
def test_transplant_onto_the_dissimilar_target(pair):
    # the whole chain with the automatic pre-alignment: no refusal, no binding to a wrong part,
    # the transplanted elephant within 1% of the diagonal of its own walk (bench/bench_dissimilar.py: 0.5%)
    from transplant.transfer.binding import bind
    from transplant.transfer.retarget import DeformationTransfer
    from transplant.registration.register import register
    from transplant.transfer.target import TargetTransfer

    d = pair
    V0, F = d.source_frames[0], d.source_faces
    r = register(V0, F, d.target_rest, d.target_faces)
    assert r.metrics["prealign"]["accepted_by"] == "max_relative_residual"
    b = bind(r.V, F, d.target_rest, d.target_faces)
    tp, sp = d.target_parts, d.source_triangle_parts()
    assert [v for v, t in zip(b.vertices, b.triangles) if not (tp[v] & sp[t])] == []
    assert len(np.intersect1d(b.vertices, d.unmatched_target_vertices())) == 0
    dt = DeformationTransfer(V0, F, r.V, frame=r.prealign.transform)
    tt = TargetTransfer(d.target_rest, d.target_faces, b, r.V)
    diag = bbox_diagonal(d.target_rest)
    err = [np.linalg.norm(tt.frame(dt.transfer(f)).V - T, axis=1).mean() / diag for f, T in zip(d.source_frames, d.target_frames)]
    still = [np.linalg.norm(d.target_rest - T, axis=1).mean() / diag for T in d.target_frames]
    assert np.mean(err) < 0.01
    assert np.mean(err) < 0.25 * np.mean(still)
