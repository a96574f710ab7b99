"""Tests for transplant.registration.diagnose: each input mistake gets its own verdict."""

import numpy as np
import pytest

from transplant.registration.diagnose import diagnose_pruning
from transplant.implicit.hrbf import HRBF
from transplant.geometry.mesh import vertex_normals


@pytest.fixture(scope="module")
def shapes():
    """A source ellipsoid and a slightly bulged target ellipsoid (642 vertices each)."""
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=3)
    V = np.asarray(m.vertices) * [1.0, 0.6, 0.4]
    F = np.asarray(m.faces)
    Vt = V * (1.0 + 0.05 * V[:, :1])
    return V, F, vertex_normals(V, F), Vt


def _target(V, F, invert=False):
    f = HRBF.fit(V, vertex_normals(V, F))
    # the fit itself never returns an inside-out distance (it flips one);
    # an inverted distance is built by flipping the sign
    return f.flipped() if invert else f


def test_the_fit_to_inward_wound_faces_is_not_inverted(shapes):
    V, F, N, Vt = shapes
    d = diagnose_pruning(V, N, HRBF.fit(Vt, vertex_normals(Vt, F[:, ::-1])))
    assert d.kind != "inverted_normals" and d.normal_agreement > 0.9


def test_matching_shapes_are_not_blamed(shapes):
    V, F, N, Vt = shapes
    d = diagnose_pruning(V, N, _target(Vt, F))
    assert d.kind == "unknown"
    assert 0.9 < d.scale_ratio < 1.1 and d.overlap > 0.9 and d.normal_agreement > 0.9
    assert d.outside_sign == 0.0


@pytest.mark.parametrize("scale", [1000.0, 0.001, 25.4])
def test_a_target_in_other_units_is_a_scale_mismatch(shapes, scale):
    V, F, N, Vt = shapes
    d = diagnose_pruning(V, N, _target(scale * Vt, F))
    assert d.kind == "scale"
    assert d.scale_ratio == pytest.approx(scale, rel=0.05)
    assert f"{1 / scale:.3g}" in d.message


def test_a_target_far_away_is_no_overlap(shapes):
    V, F, N, Vt = shapes
    d = diagnose_pruning(V, N, _target(Vt + [8.0, 0.0, 0.0], F))
    assert d.kind == "no_overlap"
    assert d.overlap == 0.0 and d.offset == pytest.approx(8.0 / np.linalg.norm([2.0, 1.2, 0.8]), rel=0.05)
    assert "translation" in d.message


def test_inverted_target_normals_are_found(shapes):
    V, F, N, Vt = shapes
    d = diagnose_pruning(V, N, _target(Vt, F, invert=True))
    assert d.kind == "inverted_normals"
    assert d.outside_sign == 1.0 and d.normal_agreement < -0.9
    assert "flip the target's faces" in d.message


def test_bad_input_is_rejected(shapes):
    V, F, N, Vt = shapes
    f = _target(Vt, F)
    with pytest.raises(ValueError, match="source normals"):
        diagnose_pruning(V, N[:10], f)
    with pytest.raises(ValueError, match="source vertices"):
        diagnose_pruning(np.full((4, 3), np.nan), N[:4], f)
