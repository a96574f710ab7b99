"""Tests for transplant.implicit.hrbf: accuracy against analytic signed distances."""

import numpy as np
import pytest

from transplant.implicit.hrbf import HRBF, wendland_c4
from transplant.geometry.pointcloud import mean_spacing
from transplant.settings import HrbfSettings

R_TORUS, r_TORUS = 1.0, 0.4


def sphere(n, rng):
    P = rng.normal(size=(n, 3))
    P /= np.linalg.norm(P, axis=1, keepdims=True)
    return P, P.copy()


def sphere_sdf(X):
    return np.linalg.norm(X, axis=1) - 1.0


def torus(n, rng, r=r_TORUS):
    # area-uniform sampling by rejection on the tube angle
    u = rng.uniform(0, 2 * np.pi, 4 * n)
    v = rng.uniform(0, 2 * np.pi, 4 * n)
    keep = rng.uniform(0, 1, 4 * n) < (R_TORUS + r * np.cos(v)) / (R_TORUS + r)
    u, v = u[keep][:n], v[keep][:n]
    N = np.stack([np.cos(v) * np.cos(u), np.cos(v) * np.sin(u), np.sin(v)], axis=1)
    C = np.stack([R_TORUS * np.cos(u), R_TORUS * np.sin(u), 0 * u], axis=1)
    return C + r * N, N


def torus_sdf(X, r=r_TORUS):
    q = np.hypot(X[:, 0], X[:, 1]) - R_TORUS
    return np.hypot(q, X[:, 2]) - r


SHAPES = {"sphere": (sphere, sphere_sdf), "torus": (torus, torus_sdf)}


@pytest.fixture(scope="module", params=sorted(SHAPES))
def fitted(request):
    sample, sdf = SHAPES[request.param]
    rng = np.random.default_rng(7)
    P, N = sample(3000, rng)
    Q, QN = sample(1000, rng)  # held-out surface samples
    return HRBF.fit(P, N), P, Q, QN, sdf


# the band test needs 3 sample spacings to be small against the feature size:
# 20K samples put 3 spacings at ~4% of the torus's minor radius 0.3
DENSE_SHAPES = {
    "sphere": (sphere, sphere_sdf),
    "torus": (lambda n, rng: torus(n, rng, 0.3), lambda X: torus_sdf(X, 0.3)),
}


@pytest.fixture(scope="module", params=sorted(DENSE_SHAPES))
def fitted_dense(request):
    sample, sdf = DENSE_SHAPES[request.param]
    rng = np.random.default_rng(7)
    P, N = sample(20000, rng)
    Q, QN = sample(1000, rng)
    return HRBF.fit(P, N), P, Q, QN, sdf


def diagonal(P):
    return float(np.linalg.norm(P.max(axis=0) - P.min(axis=0)))


def angle_deg(G, N):
    G = G / np.linalg.norm(G, axis=1, keepdims=True)
    return np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", G, N), -1, 1)))


def test_wendland_derivatives_match_finite_differences():
    t = np.linspace(0.05, 0.95, 19)
    psi, A, B = wendland_c4(t)
    e = 1e-6
    dpsi = (wendland_c4(t + e)[0] - wendland_c4(t - e)[0]) / (2 * e)
    dA = (wendland_c4(t + e)[1] - wendland_c4(t - e)[1]) / (2 * e)
    np.testing.assert_allclose(A, dpsi / t, rtol=1e-6)
    np.testing.assert_allclose(B, dA / t, rtol=1e-6)  # (psi'' - psi'/t)/t^2 = A'/t
    assert np.all(np.array(wendland_c4(np.array([1.0, 2.0]))) == 0)


def test_gradient_matches_finite_differences(fitted):
    f, P, Q, QN, _ = fitted
    X = Q[:50] + 0.03 * QN[:50]
    e = 1e-6
    fd = np.stack(
        [(f.value(X + e * ax) - f.value(X - e * ax)) / (2 * e) for ax in np.eye(3)], 1
    )
    np.testing.assert_allclose(f.gradient(X), fd, atol=1e-5)


def test_surface_accuracy(fitted):
    f, P, Q, QN, _ = fitted
    v, g = f.evaluate(Q)
    # issue target: |f| < 0.1% of the bbox diagonal at held-out samples
    # (measured with 3000 samples: 9e-6 sphere, 8e-5 torus of the diagonal)
    assert np.abs(v).max() < 1e-3 * diagonal(P)
    # gradient direction within 5 degrees of the true normal (measured 0.02
    # sphere, 0.23 torus)
    assert angle_deg(g, QN).max() < 5.0


def test_signed_distance_in_band(fitted_dense):
    f, P, Q, QN, sdf = fitted_dense
    h = f.spacing
    rng = np.random.default_rng(7)
    mag = rng.uniform(0.5, 3.0, Q.shape[0])
    off = mag * rng.choice([-1.0, 1.0], Q.shape[0]) * h
    X = Q + off[:, None] * QN
    d = sdf(X)
    v = f.value(X)
    assert np.all(np.sign(v) == np.sign(d))
    rel = np.abs(v - d) / np.abs(d)
    # issue target: within 10% of the true signed distance up to 3 sample
    # spacings. Each level's Hermite kernels bend f along the normal by about
    # (its gradient correction) * 9 (t / s_l)^2, so the error grows with the
    # offset t. Measured maxima: sphere 2.5% / 5.0% and torus 3.2% / 7.6% at
    # 1.5 / 3 spacings (worst on the torus's convex outside).
    assert rel[mag <= 1.5].max() < 0.05, rel[mag <= 1.5].max()
    assert rel.max() < 0.10, rel.max()
    # and the surface criteria hold on the dense samples too
    vq, gq = f.evaluate(Q)
    assert np.abs(vq).max() < 1e-3 * diagonal(P)
    assert angle_deg(gq, QN).max() < 5.0


def test_far_field_is_defined_and_signed():
    rng = np.random.default_rng(7)
    P, N = sphere(1000, rng)
    f = HRBF.fit(P, N, settings=HrbfSettings(voxel=None))  # unaveraged: the points stay exactly on the sphere
    X = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 1.5], [3.0, 0.0, 0.0], [100.0, 0, 0]])
    v, g = f.evaluate(X)
    assert np.all(np.isfinite(v)) and np.all(np.isfinite(g))
    assert v[0] < 0 and v[1] > 0 and v[2] >= 0
    assert v[3] == 0 and np.all(g[3] == 0)  # beyond the coarsest support
    np.testing.assert_allclose(f.nearest_point_distance(X[[0]]), [1.0], atol=1e-12)


def test_noisy_positions_degrade_gracefully():
    rng = np.random.default_rng(7)
    P, N = sphere(3000, rng)
    Q, QN = sphere(1000, rng)
    diag = diagonal(P)
    Pn = P + rng.normal(scale=0.002 * diag, size=P.shape)
    # setting for noisy scans: stop at 4 spacings and regularise; every
    # sample is fitted (voxel averaging has its own test below)
    f = HRBF.fit(Pn, N, settings=HrbfSettings(voxel=None, regularization=1.0, finest_spacing=4 * mean_spacing(Pn)))
    v, g = f.evaluate(Q)
    # noise sigma is 0.2% of the diagonal; the fit averages it: measured max
    # |f| = 0.47% of the diagonal (2.3 sigma, the worst of 1000 samples) and
    # max angle 3.3 deg at clean held-out samples; the bounds leave margin.
    assert np.abs(v).max() < 6e-3 * diag
    assert angle_deg(g, QN).max() < 10.0


def test_save_load_round_trip(tmp_path, fitted):
    f, P, Q, _, _ = fitted
    path = tmp_path / "f.npz"
    f.save(path)
    f.save(tmp_path / "new" / "dir" / "f.npz")  # creates missing directories
    assert (tmp_path / "new" / "dir" / "f.npz").is_file()
    g = HRBF.load(path)
    np.testing.assert_array_equal(g.points, f.points)
    assert g.spacing == f.spacing
    a, b = f.evaluate(Q), g.evaluate(Q)
    np.testing.assert_array_equal(a.value, b.value)
    np.testing.assert_array_equal(a.gradient, b.gradient)
    # no temporary file left behind
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f.npz", "new"]
    assert [p.name for p in (tmp_path / "new" / "dir").iterdir()] == ["f.npz"]


def test_evaluate_consistent_with_value_gradient(fitted):
    f, _, Q, _, _ = fitted
    v, g = f.evaluate(Q[:100])
    np.testing.assert_array_equal(v, f.value(Q[:100]))
    np.testing.assert_array_equal(g, f.gradient(Q[:100]))
    assert f.evaluate(np.zeros((0, 3))).value.shape == (0,)


@pytest.mark.parametrize(
    "points, normals, match",
    [
        (np.zeros((0, 3)), np.zeros((0, 3)), "empty"),
        (np.array([[np.nan, 0, 0], [1, 0, 0]]), np.ones((2, 3)), "NaN"),
        (np.ones((3, 3)), np.ones((2, 3)), "same shape"),
        (np.ones((3, 2)), np.ones((3, 2)), r"shape \(n, 3\)"),
        (np.eye(3), np.array([[1.0, 0, 0], [0, 0, 0], [0, 0, 1]]), "zero-length"),
    ],
)
def test_fit_rejects_bad_input(points, normals, match):
    with pytest.raises(ValueError, match=match):
        HRBF.fit(points, normals)


def test_a_very_sparse_frame_is_logged(caplog):
    import logging

    P, N = sphere(50, np.random.default_rng(7))
    with caplog.at_level(logging.WARNING, logger="transplant.implicit.hrbf"):
        HRBF.fit(P, N, source="scans/010.ply")
    assert "scans/010.ply: only 50 points to fit" in caplog.text


def test_fit_errors_name_the_source_and_the_fix():
    P, N = sphere(100, np.random.default_rng(7))
    with pytest.raises(ValueError, match=r"all 50 points of scans/003.ply coincide.*remove the frame"):
        HRBF.fit(np.ones((50, 3)), N[:50], source="scans/003.ply")
    # a triangle soup: every vertex written once per face, so each has an exact twin
    with pytest.raises(ValueError, match=r"target.obj: every point has an exact duplicate.*triangle soup"):
        HRBF.fit(np.vstack([P, P]), np.vstack([N, N]), settings=HrbfSettings(voxel=None), source="target.obj")
    Nz = N.copy()
    Nz[5] = 0
    with pytest.raises(ValueError, match=r"normals of target.obj hold 1 zero-length.*check_target_mesh"):
        HRBF.fit(P, Nz, source="target.obj")
    with pytest.raises(ValueError, match=r"s.ply has 1 point"):
        HRBF.fit(P[:1], N[:1], source="s.ply")
    with pytest.raises(ValueError, match="voxel"):
        HRBF.fit(P, N, settings=HrbfSettings(voxel=2.0))
    # with the default averaging the duplicates merge and the fit works
    f = HRBF.fit(np.vstack([P, P]), np.vstack([N, N]))
    assert len(f.points) == len(P)


def _sparse_and_dense_errors(n_dense: int, noise: float):
    """Median |f| / diagonal and median angle (deg) at 2000 clean held-out sphere
    points: 40K noisy samples fitted point by point, then ``n_dense`` with the
    default voxel averaging (depth noise ``noise`` x diagonal in both)."""
    rng = np.random.default_rng(7)
    Q, QN = sphere(2000, rng)
    errs = []
    for n, vox in ((40_000, None), (n_dense, 0.004)):
        P, N = sphere(n, rng)
        diag = diagonal(P)
        Pn = P + rng.normal(scale=noise * diag, size=(n, 1)) * N
        v, g = HRBF.fit(Pn, N, settings=HrbfSettings(voxel=vox)).evaluate(Q)
        errs.append((np.median(np.abs(v)) / diag, np.median(angle_deg(g, QN))))
    return errs


@pytest.mark.slow
def test_dense_scan_fits_at_least_as_well_as_a_sparse_one():
    """300K noisy samples of the unit sphere with the default voxel averaging
    against 40K samples fitted point by point (depth noise 0.1% of the
    diagonal in both), at clean held-out points.

    Measured: median |f| 0.030% vs 0.042% of the diagonal, median gradient
    angle 3.6 vs 5.0 degrees, from 63K averaged points. The bounds ask for
    15% better on each.
    """
    (f_sparse, a_sparse), (f_dense, a_dense) = _sparse_and_dense_errors(300_000, 0.001)
    assert f_dense < 0.85 * f_sparse
    assert a_dense < 0.85 * a_sparse


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"support": 1.0}, "hrbf.support has bad value"),
        ({"ratio": 1.0}, "hrbf.ratio has bad value"),
        ({"regularization": -1.0}, "hrbf.regularization has bad value"),
        ({"solver": "lu"}, "hrbf.solver has bad value"),
        ({"levels": 0}, "hrbf.levels has bad value"),
        ({"finest_spacing": 0.0}, "hrbf.finest_spacing has bad value"),
        ({"voxel": -0.1}, "hrbf.voxel has bad value"),
        ({"voxel": float("nan")}, "hrbf.voxel has bad value"),
    ],
)
def test_fit_rejects_bad_parameters(kwargs, match):
    P, N = sphere(100, np.random.default_rng(7))
    with pytest.raises(ValueError, match=match):  # the settings object refuses it
        HRBF.fit(P, N, settings=HrbfSettings(**kwargs))


def test_cg_and_cholesky_agree():
    # CG stops at a relative residual of 1e-6; the fields must agree closely
    rng = np.random.default_rng(7)
    P, N = torus(3000, rng)
    Q, QN = torus(300, rng)
    X = Q + 0.05 * QN
    a = HRBF.fit(P, N, settings=HrbfSettings(solver="cholmod")).evaluate(X)
    b = HRBF.fit(P, N, settings=HrbfSettings(solver="cg")).evaluate(X)
    np.testing.assert_allclose(b.value, a.value, atol=1e-6)
    np.testing.assert_allclose(b.gradient, a.gradient, atol=1e-5)


def reference_evaluate(f, X):
    """Plain dense evaluation of the fitted sum over every level and centre."""
    val = np.zeros(X.shape[0])
    grad = np.zeros((X.shape[0], 3))
    for lv in f.levels:
        s = lv.support
        x = (X[:, None, :] - lv.centres[None]) / s  # (q, m, 3)
        t = np.linalg.norm(x, axis=2)
        psi, A, B = wendland_c4(t)
        a, b = lv.coef[:, 0], lv.coef[:, 1:]
        xb = np.einsum("qmc,mc->qm", x, b)
        val += (psi * a + A * xb).sum(axis=1)
        w = A * a + B * xb
        grad += (np.einsum("qm,qmc->qc", w, x) + A @ b) / s
    return val, grad


def test_fast_evaluation_matches_dense_reference(fitted):
    # covers the dense (few centres), the k-NN and the spatially sorted,
    # threaded block paths (more than one block of queries)
    f, _, Q, QN, _ = fitted
    rng = np.random.default_rng(7)
    X = np.concatenate([Q, Q + 0.05 * QN, rng.uniform(-2, 2, (3000, 3))])
    got = f.evaluate(X)
    val, grad = reference_evaluate(f, X)
    np.testing.assert_allclose(got.value, val, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(got.gradient, grad, rtol=1e-10, atol=1e-11)


def test_load_rejects_corrupt_and_missing(tmp_path):
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip file")
    with pytest.raises(ValueError, match="bad.npz"):
        HRBF.load(bad)
    other = tmp_path / "other.npz"
    np.savez(other, x=np.zeros(3))
    with pytest.raises(ValueError, match="other.npz"):
        HRBF.load(other)
    with pytest.raises(ValueError, match="missing.npz"):
        HRBF.load(tmp_path / "missing.npz")


def _dense_reference(levels, X):
    """The HRBF sum of Eq. (1) over every centre of every level (no culling)."""
    from transplant.implicit.hrbf import wendland_c4

    f = np.zeros(len(X))
    g = np.zeros((len(X), 3))
    for lv in levels:
        d = (X[:, None, :] - lv.centres[None]) / lv.support
        psi, A, B = wendland_c4(np.linalg.norm(d, axis=2))
        a, b = lv.coef[:, 0], lv.coef[:, 1:]
        xb = np.einsum("qmk,mk->qm", d, b)
        f += psi @ a + (A * xb).sum(axis=1)
        g += (np.einsum("qm,qmk->qk", B * xb + A * a, d) + A @ b) / lv.support
    return f, g


def test_compiled_sum_matches_the_dense_sum(fitted):
    # the grid culling only skips centres outside the support: near, far and
    # outside-the-grid queries give the dense sum to rounding
    f, _, Q, QN, _ = fitted
    rng = np.random.default_rng(11)
    lo, hi = f.points.min(axis=0), f.points.max(axis=0)
    X = np.concatenate([
        Q[:150] + 0.05 * QN[:150],
        rng.uniform(lo - 0.5 * (hi - lo), hi + 0.5 * (hi - lo), size=(100, 3)),
        [[1e6, -1e6, 3.0]],
    ])
    rf, rg = _dense_reference(f.levels, X)
    got = f.evaluate(X)
    scale = np.abs(rf).max()
    np.testing.assert_allclose(got.value, rf, rtol=0, atol=1e-12 * scale)
    np.testing.assert_allclose(got.gradient, rg, rtol=0, atol=1e-10)
    assert got.value[-1] == 0.0 and np.all(got.gradient[-1] == 0.0)


def test_compiled_sum_with_capped_grid_matches_the_dense_sum():
    # a support far below extent / 256 puts several supports in one cell
    from transplant.implicit.hrbf import HRBF, _Level

    rng = np.random.default_rng(5)
    C = rng.uniform(0.0, 1.0, size=(3000, 3))
    coef = rng.standard_normal((3000, 4))
    h = HRBF(C, 0.01, [_Level(C, coef, 0.001), _Level(C[:40], coef[:40], 0.7)])
    X = C[:200] + 0.0004 * rng.standard_normal((200, 3))
    assert h.levels[0].grid.cell > 0.001
    rf, rg = _dense_reference(h.levels, X)
    got = h.evaluate(X)
    np.testing.assert_allclose(got.value, rf, rtol=0, atol=1e-12)
    np.testing.assert_allclose(got.gradient, rg, rtol=0, atol=1e-9)


def test_non_finite_queries_give_nan_and_leave_the_others(fitted):
    f = fitted[0]
    X = f.points[:4].copy()
    X[1, 2] = np.nan
    X[2, 0] = np.inf
    got = f.evaluate(X)
    ref = f.evaluate(X[[0, 3]])
    assert np.isnan(got.value[1]) and np.isnan(got.value[2]) and np.isnan(got.gradient[1:3]).all()
    np.testing.assert_array_equal(got.value[[0, 3]], ref.value)


def test_max_level_evaluates_the_coarsest_levels(fitted):
    from transplant.implicit.hrbf import _evaluate_levels

    h = fitted[0]
    n = len(h.levels)
    assert n >= 2
    rng = np.random.default_rng(3)
    X = h.points[:50] + 0.01 * rng.standard_normal((50, 3))
    full = h.evaluate(X)
    for m in (None, -1, n - 1):
        f, g = h.evaluate(X, max_level=m)
        np.testing.assert_array_equal(f, full.value)
        np.testing.assert_array_equal(g, full.gradient)
    for m, k in ((0, 1), (-2, n - 1)):
        f, g = h.evaluate(X, max_level=m)
        rf, rg = _evaluate_levels(h.levels[:k], np.ascontiguousarray(X))
        np.testing.assert_allclose(f, rf)
        np.testing.assert_allclose(g, rg)
        np.testing.assert_allclose(h.value(X, max_level=m), rf)
        np.testing.assert_allclose(h.gradient(X, max_level=m), rg)
    # the finest level adds a correction: dropping it changes the values
    assert not np.allclose(h.value(X, max_level=-2), full.value)
    with pytest.raises(ValueError, match="max_level"):
        h.evaluate(X, max_level=n)
    with pytest.raises(ValueError, match="max_level"):
        h.evaluate(X, max_level=-n - 1)


def test_point_grid_distances_are_exact_near_and_far():
    from scipy.spatial import cKDTree

    from transplant.implicit.kernel import PointGrid

    rng = np.random.default_rng(4)
    P = rng.normal(size=(5000, 3))
    P /= np.linalg.norm(P, axis=1, keepdims=True)
    grid = PointGrid(P, 0.01)
    near = P[:500] + 0.02 * rng.normal(size=(500, 3))
    inside = 0.3 * rng.normal(size=(300, 3))  # several cells from every point
    far = rng.uniform(-50.0, 50.0, size=(50, 3))  # beyond the ring search: KD-tree
    X = np.concatenate([near, inside, far, [[np.nan, 0.0, 0.0]]])
    d = grid.distance(X)
    ref, _ = cKDTree(P).query(X[:-1])
    np.testing.assert_allclose(d[:-1], ref, rtol=0, atol=1e-12)
    assert np.isnan(d[-1])
    assert grid.distance(np.empty((0, 3))).shape == (0,)
    # the indices are rows of the points as given (the grid stores them in cell order)
    d2, j = grid.nearest(X)
    _, ref_j = cKDTree(P).query(X[:-1])
    np.testing.assert_array_equal(j[:-1], ref_j)
    np.testing.assert_array_equal(d2, d)
    assert j[-1] == -1



def test_bucketing_is_a_stable_sort_by_cell():
    """The compiled counting sort gives the order of a stable argsort of the linear cell index."""
    from transplant.implicit.kernel import _bucket

    rng = np.random.default_rng(5)
    P = np.concatenate([rng.random((3000, 3)), np.zeros((20, 3)), np.ones((20, 3))])  # ties and the top corner
    for cell in (0.013, 0.1, 2.0):
        order, start, dims, lo = _bucket(P, cell)
        key = np.minimum(np.floor((P - lo) / cell).astype(np.int64), dims - 1)
        lin = (key[:, 0] * dims[1] + key[:, 1]) * dims[2] + key[:, 2]
        np.testing.assert_array_equal(order, np.argsort(lin, kind="stable"))
        np.testing.assert_array_equal(np.diff(start), np.bincount(lin, minlength=int(np.prod(dims))))
    order, start, dims, _ = _bucket(np.empty((0, 3)), 0.1)
    assert order.shape == (0,) and start.tolist() == [0, 0]


@pytest.mark.slow
def test_noisier_dense_scans_get_wider_voxels(caplog):
    """Depth noise 0.2% of the diagonal, half the default voxel: 400K samples
    of the unit sphere against 40K fitted point by point.

    Voxels of the default width would leave biased means (measured median
    |f| 0.098% of the diagonal, worse than the sparse fit's 0.085%). The fit
    measures the noise and widens the voxels to 3 sigmas: measured 0.014%
    and a median angle of 0.9 degrees against 8.9. The bounds ask for 3x
    better on both, and for the widening to be logged.
    """
    import logging

    with caplog.at_level(logging.INFO, logger="transplant.implicit.hrbf"):
        (f_sparse, a_sparse), (f_dense, a_dense) = _sparse_and_dense_errors(400_000, 0.002)
    assert f_dense * 3 < f_sparse and a_dense * 3 < a_sparse
    assert "depth noise" in caplog.text
