"""Tests of transplant.deform.graph (Sumner, Schmid & Pauly 2007)."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from transplant.deform.graph import DeformationGraph, farthest_point_sampling


@pytest.fixture
def ellipsoid():
    s = trimesh.creation.icosphere(3)
    return s.vertices * [2.0, 1.0, 0.7], np.asarray(s.faces)


def test_identity_and_affine_reproduction(ellipsoid):
    V, F = ellipsoid
    g = DeformationGraph.from_mesh(V, F, n_nodes=60)
    assert g.n_nodes == 60 and g.k == 4
    assert np.allclose(g.deform(g.identity()), V, atol=1e-12)
    # weights sum to one, so one global affine map on every node is reproduced
    rng = np.random.default_rng(7)
    M = np.eye(3) + 0.3 * rng.normal(size=(3, 3))
    t = rng.normal(size=3)
    X = np.empty((g.n_nodes, 3, 4))
    X[:, :, :3] = M
    # A_j(x) = M (x - p_j) + p_j + t_j = M x + t  <=>  t_j = t + M p_j - p_j
    X[:, :, 3] = t + g.nodes @ M.T - g.nodes
    assert np.allclose(g.deform(X), V @ M.T + t, atol=1e-10)


def test_weights_match_plain_formula(ellipsoid):
    # on a convex closed surface the geodesic candidate set contains the
    # Euclidean k+1 nearest nodes, so weights must equal the plain formula
    V, F = ellipsoid
    g = DeformationGraph.from_mesh(V, F, n_nodes=80)
    d, idx = cKDTree(g.nodes).query(V, k=5)
    w = (1.0 - d[:, :4] / d[:, 4:5]) ** 2
    w /= w.sum(axis=1, keepdims=True)
    dense_ref = np.zeros((len(V), g.n_nodes))
    np.put_along_axis(dense_ref, idx[:, :4], w, axis=1)
    assert np.allclose(g.weights.toarray(), dense_ref, atol=1e-12)
    assert np.all(g.vertex_weights >= 0)
    assert np.allclose(g.vertex_weights.sum(axis=1), 1.0)


def test_edges_are_shared_influence(ellipsoid):
    V, F = ellipsoid
    g = DeformationGraph.from_mesh(V, F, n_nodes=50)
    W = (g.weights > 0).astype(float)
    C = (W.T @ W).toarray()
    np.fill_diagonal(C, 0.0)
    ref = np.argwhere(np.triu(C) > 0)
    assert np.array_equal(g.edges, ref)
    assert np.all(g.edges[:, 0] < g.edges[:, 1])


def test_touching_parts_are_not_glued():
    # two spheres 1% of a radius apart: spatially adjacent nodes on different
    # components must share neither vertices nor edges
    s = trimesh.creation.icosphere(3)
    V = np.vstack([s.vertices, s.vertices + [2.01, 0.0, 0.0]])
    F = np.vstack([s.faces, s.faces + len(s.vertices)])
    g = DeformationGraph.from_mesh(V, F, n_nodes=40)
    part = (g.nodes[:, 0] > 1.005).astype(int)
    vpart = (V[:, 0] > 1.005).astype(int)
    assert np.all(part[g.vertex_nodes] == vpart[:, None])
    assert np.all(part[g.edges[:, 0]] == part[g.edges[:, 1]])


def test_component_without_sample_gets_a_node():
    big = trimesh.creation.icosphere(3)
    small = trimesh.creation.icosphere(1)
    V = np.vstack([big.vertices * 10.0, small.vertices * 0.01 + [30.0, 0, 0]])
    F = np.vstack([big.faces, small.faces + len(big.vertices)])
    g = DeformationGraph.from_mesh(V, F, n_nodes=6, k=2)
    assert np.any(g.nodes[:, 0] > 29.0)
    assert np.allclose(g.deform(g.identity()), V)


def test_farthest_point_sampling_covering():
    rng = np.random.default_rng(7)
    P = rng.uniform(size=(2000, 3))
    idx = farthest_point_sampling(P, spacing=0.2)
    d, _ = cKDTree(P[idx]).query(P)
    assert d.max() <= 0.2
    assert len(np.unique(idx)) == len(idx)
    assert len(farthest_point_sampling(P, 37)) == 37
    # spacing option of the graph gives a covering as well
    s = trimesh.creation.icosphere(3)
    g = DeformationGraph.from_mesh(s.vertices, s.faces, spacing=0.5)
    assert cKDTree(g.nodes).query(s.vertices)[0].max() <= 0.5


def test_errors(ellipsoid):
    V, F = ellipsoid
    with pytest.raises(ValueError, match="n_nodes"):
        DeformationGraph.from_mesh(V, F, n_nodes=3, k=4)
    with pytest.raises(ValueError, match="k must be"):
        DeformationGraph.from_mesh(V, F, k=0)
    with pytest.raises(ValueError, match="F must be"):
        DeformationGraph.from_mesh(V, F + len(V))
    with pytest.raises(ValueError, match="V must be"):
        DeformationGraph.from_mesh(V[:, :2], F)
    g = DeformationGraph.from_mesh(V, F, n_nodes=20)
    with pytest.raises(ValueError, match="X must have shape"):
        g.deform(np.zeros((3, 3, 4)))
    with pytest.raises(ValueError, match="n or spacing"):
        farthest_point_sampling(V)
    with pytest.raises(ValueError, match="spacing must be positive"):
        farthest_point_sampling(V, spacing=-1.0)


def test_farthest_point_sampling_matches_plain_reference():
    # the vectorised sampler (squared distances by one product per pick)
    # picks exactly what the plain greedy loop over exact distances picks
    rng = np.random.default_rng(7)
    P = rng.normal(size=(500, 3)) * [3.0, 1.0, 0.5] + 100.0
    start = 17
    ref = [start]
    d = np.linalg.norm(P - P[start], axis=1)
    for _ in range(79):
        j = int(np.argmax(d))
        ref.append(j)
        d = np.minimum(d, np.linalg.norm(P - P[j], axis=1))
    assert farthest_point_sampling(P, 80, start=start).tolist() == ref


def test_rigid_maps_reproduce_a_rigid_motion_and_reject_bad_input():
    from scipy.spatial.transform import Rotation

    s = trimesh.creation.icosphere(3)
    V = np.asarray(s.vertices) * [1.5, 1.0, 0.6]
    g = DeformationGraph.from_mesh(V, s.faces, n_nodes=40)
    R = Rotation.from_rotvec([0.5, -0.2, 0.9]).as_matrix()
    Y = V @ R.T + [0.3, -0.1, 2.0]
    X = g.rigid_maps(Y)
    # every node carries the motion's rotation, and the blend reproduces it
    assert np.abs(X[:, :, :3] - R).max() < 1e-9
    assert np.abs(g.deform(X) - Y).max() < 1e-9
    with pytest.raises(ValueError, match="Y must be finite positions"):
        g.rigid_maps(Y[:-1])
