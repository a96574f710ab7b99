"""Tests of transplant.tracking.template: Poisson template from a partial scan, loading."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.sparse.csgraph import connected_components
import scipy.sparse as sp

from transplant.io.meshio import write_mesh
from transplant.tracking.template import build_template, edge_length_for, largest_component, load_template, trim_to_points
from transplant.settings import TemplateSettings


def _cap_scan(rng, n=12000, z_min=-0.3, noise=0.001):
    """Noisy samples of the unit sphere above ``z = z_min`` (a scan with a hole), exact normals."""
    P = rng.normal(size=(n, 3))
    P /= np.linalg.norm(P, axis=1, keepdims=True)
    P = P[P[:, 2] > z_min]
    N = P.copy()
    return P + noise * rng.normal(size=P.shape), N


def _n_components(V, F):
    I = np.concatenate([F[:, 0], F[:, 1], F[:, 2]])
    J = np.concatenate([F[:, 1], F[:, 2], F[:, 0]])
    return connected_components(sp.coo_matrix((np.ones(len(I)), (I, J)), shape=(len(V), len(V))), directed=False)[0]


@pytest.fixture(scope="module")
def cap_template():
    rng = np.random.default_rng(7)
    P, N = _cap_scan(rng)
    return P, build_template(P, N, settings=TemplateSettings(target_vertices=1500, poisson_depth=7))


def test_template_lies_on_the_scanned_sphere(cap_template):
    P, (V, F) = cap_template
    r = np.linalg.norm(V, axis=1)
    # The scan noise is 0.001 (0.05% of the diagonal 2); Poisson at depth 7 plus
    # remeshing (max surface deviation = edge length, ~0.06, but projected back)
    # stays within a few noise levels on average; a chord of a unit sphere
    # with edge 0.07 sags by h^2/8 ~ 0.0006, so 0.003 mean / 0.015 max is a
    # meaningful bound (a non-trimmed Poisson cap bulging over the hole
    # deviates by > 0.1).
    assert np.mean(np.abs(r - 1.0)) < 0.003
    assert np.max(np.abs(r - 1.0)) < 0.015


def test_template_is_trimmed_single_component_of_requested_size(cap_template):
    P, (V, F) = cap_template
    # the invented surface over the hole (z < -0.3) is trimmed: nothing
    # farther than the trimming radius (3 spacings ~ 0.05) below the scan
    assert V[:, 2].min() > -0.3 - 0.08
    assert _n_components(V, F) == 1
    # the vertex count is corrected once from a trial remeshing: within 20%
    assert abs(len(V) - 1500) < 0.2 * 1500
    used = np.zeros(len(V), bool)
    used[F.ravel()] = True
    assert used.all()


def test_template_edge_length_option():
    rng = np.random.default_rng(7)
    P, N = _cap_scan(rng, n=6000)
    diag = float(np.linalg.norm(P.max(axis=0) - P.min(axis=0)))
    V, F = build_template(P, N, settings=TemplateSettings(edge_length=0.1 / diag, poisson_depth=6))  # a fraction of the diagonal
    e = np.linalg.norm(V[F[:, [1, 2, 0]]] - V[F], axis=2).ravel()
    # isotropic remeshing keeps edges within [4/5, 4/3] of the target
    assert 0.06 < np.median(e) < 0.14


def test_edge_length_for_round_trip():
    # an ideal closed equilateral mesh: A = 2 n sqrt(3)/4 h^2 exactly
    h = edge_length_for(2 * 1000 * np.sqrt(3) / 4 * 0.01, 1000)
    assert h == pytest.approx(0.1)


def test_trim_and_largest_component():
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [5, 5, 5], [6, 5, 5], [5, 6, 5], [5, 5, 6]], float)
    F = np.array([[0, 1, 2], [3, 4, 5], [3, 5, 6]])
    Vk, Fk = largest_component(V, F)
    assert len(Vk) == 4 and len(Fk) == 2
    Vt, Ft = trim_to_points(V, F, V[:3], 0.5)
    assert len(Ft) == 1 and len(Vt) == 3


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(normals_shape=(10, 3)), "normals must have the shape"),
        (dict(edge_length=-1.0), "edge_length must be a positive"),
        (dict(target_vertices=2), "template.target_vertices has bad value 2"),
        (dict(trim_spacings=0.0), "template.trim_spacings has bad value 0.0"),
        (dict(poisson_depth=0), "template.poisson_depth has bad value 0"),
        (dict(remesh_iterations=0), "template.remesh_iterations has bad value 0"),
        (dict(zero_normal=True), "normals are zero"),
    ],
)
def test_build_template_rejects_bad_input(kwargs, match):
    rng = np.random.default_rng(7)
    P, N = _cap_scan(rng, n=200)
    if kwargs.pop("zero_normal", False):
        N[0] = 0.0
    shape = kwargs.pop("normals_shape", None)
    if shape is not None:
        N = np.ones(shape)
    with pytest.raises(ValueError, match=match):
        build_template(P, N, settings=TemplateSettings(**kwargs))


def test_build_template_rejects_tiny_scan():
    with pytest.raises(ValueError, match="only 5 points"):
        build_template(np.eye(5, 3), np.ones((5, 3)))
    rng = np.random.default_rng(7)
    P, N = _cap_scan(rng, n=200)
    with pytest.raises(ValueError, match=r"scans/000.ply: the scan it is built from has only 10 points.*give a template mesh"):
        build_template(P[:10], N[:10], name="scans/000.ply")


def test_load_template(tmp_path):
    # an octahedron: closed, manifold, one component
    V = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)
    F = np.array([[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]])
    write_mesh(tmp_path / "oct.ply", V, F)
    Vl, Fl = load_template(tmp_path / "oct.ply")
    assert np.allclose(Vl, V) and (Fl == F).all()

    write_mesh(tmp_path / "two.ply", np.vstack([V, V + 5]), np.vstack([F, F + 6]))
    with pytest.raises(ValueError, match="2 connected components"):
        load_template(tmp_path / "two.ply")

    # a fin: a third triangle on edge (0, 2) makes it non-manifold
    Vn = np.vstack([V, [[0.5, 0.5, 3.0]]])
    Fn = np.vstack([F, [[0, 2, 6]]])
    write_mesh(tmp_path / "fin.ply", Vn, Fn)
    with pytest.raises(ValueError, match="non-manifold"):
        load_template(tmp_path / "fin.ply")

    write_mesh(tmp_path / "iso.ply", np.vstack([V, [[9.0, 9.0, 9.0]]]), F)
    with pytest.raises(ValueError, match="isolated"):
        load_template(tmp_path / "iso.ply")

    with pytest.raises(ValueError, match="does not exist"):
        load_template(tmp_path / "missing.ply")


def test_slivers_and_their_lone_vertices_are_dropped():
    import trimesh

    from transplant.io.meshio import Mesh
    from transplant.tracking.template import _drop_slivers

    s = trimesh.creation.icosphere(subdivisions=2)
    V, F = np.asarray(s.vertices), np.asarray(s.faces)
    # an "ear": a new vertex on a needle triangle hanging off one edge
    ear = V[F[0, 0]] + 1e-9 * (V[F[0, 1]] - V[F[0, 0]])
    V2 = np.vstack([V, ear])
    F2 = np.vstack([F, [[F[0, 0], F[0, 1], len(V)]]])
    out = _drop_slivers(Mesh(V2, F2))
    assert len(out.V) == len(V) and len(out.F) == len(F)
    np.testing.assert_allclose(out.V, V)
