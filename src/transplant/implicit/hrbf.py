"""Hierarchical, compactly supported Hermite RBF implicit f_P (paper Eq. 1).

The per-frame signed distance ``f_P`` of Süßmuth, Zollhöfer & Greiner (2010),
Eq. (1), fitted to an unordered point cloud with normals. The fit combines

* **Hermite RBF interpolation** (Macêdo, Gois & Velho 2011): at every centre
  ``c_j`` both the value (``f(c_j) = 0``) and the gradient
  (``grad f(c_j) = n_j``) are prescribed, so no off-surface points are
  needed and the normals fix the sign and the slope of ``f``;
* a **coarse-to-fine hierarchy of compactly supported kernels** in the
  spirit of the hierarchical floating RBFs of Süßmuth, Meyer & Greiner (2010):
  level ``l`` uses the centres of a Poisson-disk subsample with spacing
  ``h_l = finest_spacing * ratio**(L-1-l)`` (pairwise distances ``>= h_l``;
  level ``l`` is a subsample of level ``l+1``'s centres) and a Wendland C4
  kernel with support ``s_l = support * h_l``; it interpolates the
  *residual* left by levels ``0..l-1`` at its own centres. Every level is a
  sparse symmetric positive definite system with four unknowns per centre,
  solved by sparse Cholesky (CHOLMOD) or, for large levels, by block-Jacobi
  preconditioned conjugate gradients.

The fitted function is

.. math::

    f(x) = \\sum_l \\sum_{j \\in C_l} \\alpha_j \\phi_l(x - c_j)
           + \\langle \\beta_j, \\nabla \\phi_l(x - c_j) \\rangle,
    \\qquad \\phi_l(d) = \\psi(|d| / s_l),

with the Wendland C4 function
``psi(t) = (1 - t)^6 (35 t^2 + 18 t + 3)`` for ``t < 1`` and 0 otherwise.

Behaviour away from the data: ``f`` is C4-smooth everywhere. Within a band of
a few finest spacings it approximates the signed distance (positive on the
side the normals point to). Further out only the coarse levels contribute;
``f`` keeps the correct sign and grows roughly linearly up to about
``s_0 / 4`` (with the defaults at least half a bounding-box diagonal) from
the data, then flattens and decays smoothly to exactly 0 at distance ``s_0``
(2 to 4 diagonals with the defaults) from the coarsest centres; beyond that ``f = 0`` and
``grad f = 0``. Callers that may be far from the data should test
:meth:`HRBF.nearest_point_distance`.

References
----------
.. [1] C. Süßmuth, M. Zollhöfer, G. Greiner, "Animation transplantation",
   Computer Animation and Virtual Worlds 21 (2010), Eq. (1).
.. [2] I. Macêdo, J. P. Gois, L. Velho, "Hermite radial basis functions
   implicits", Computer Graphics Forum 30(1) (2011).
.. [3] J. Süßmuth, Q. Meyer, G. Greiner, "Surface reconstruction based on
   hierarchical floating radial basis functions", Computer Graphics Forum
   29(6) (2010).
.. [4] H. Wendland, "Piecewise polynomial, positive definite and compactly
   supported radial functions of minimal degree", Adv. Comput. Math. 4 (1995).
.. [5] L.-Y. Wei, "Parallel Poisson disk sampling", SIGGRAPH 2008.
"""

from __future__ import annotations

import logging
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

from transplant.implicit.kernel import Grid, PointGrid, build_grid, evaluate_grids, wendland_c4_factors
from transplant.io.meshio import atomic_path
from transplant.geometry.pointcloud import as_points, mean_spacing, occupied_voxels, poisson_disk_subsample, voxel_average
from transplant.settings import HrbfSettings, takes_settings

try:  # CHOLMOD supernodal Cholesky; scipy's SuperLU is the fallback
    from sksparse.cholmod import cholesky as _cholmod
except ImportError:  # pragma: no cover - scikit-sparse is a hard dependency
    _cholmod = None

__all__ = ["HRBF", "Evaluation", "fit_hrbf", "wendland_c4"]

log = logging.getLogger(__name__)

_FORMAT_VERSION = 1
_FEW_POINTS = 200  # fits to fewer points are logged as a warning
_CG_MIN = 2000  # levels with more centres are solved by CG with solver='auto'
_CG_RTOL = 1e-6  # relative residual of the CG solves
_AVERAGE_MIN = 2.0  # average only when occupied voxels hold this many points on average
_NOISE_VOXELS = 3.0  # the averaging voxel is at least this many times the depth noise ...
_VOXEL_MAX = 0.02  # ... up to this fraction of the bounding-box diagonal
_NOISE_SAMPLES = 20_000  # input points that estimate the depth noise


class Evaluation(NamedTuple):
    """Value and gradient of ``f`` at query points."""

    value: np.ndarray  #: (m,) float64
    gradient: np.ndarray  #: (m, 3) float64


def wendland_c4(t: np.ndarray):
    """Wendland C4 profile and the two derivative factors the Hermite fit needs.

    For ``phi(d) = psi(|d| / s)`` with ``x = d / s`` and ``t = |x|``:
    ``grad phi = A(t) x / s`` and ``hess phi = (B(t) x x^T + A(t) I) / s**2``.

    Parameters
    ----------
    t : array_like
        Normalised distances ``|d| / s``; values ``>= 1`` give 0.

    Returns
    -------
    psi, A, B : ndarray
        ``psi = (1-t)^6 (35 t^2 + 18 t + 3)``, ``A = psi'(t) / t =
        -56 (1-t)^5 (5 t + 1)``, ``B = (psi'' - psi'/t) / t^2 = 1680 (1-t)^4``.

    Examples
    --------
    >>> [float(v) for v in wendland_c4(np.array(0.0))]
    [3.0, -56.0, 1680.0]
    """
    return wendland_c4_factors(np.minimum(t, 1.0))


@dataclass
class _Level:
    """One level of the hierarchy: centres, coefficients, kernel support."""

    centres: np.ndarray  # (m, 3)
    coef: np.ndarray  # (m, 4): alpha, b with beta = s b
    support: float  # s_l
    _grid: Grid | None = field(default=None, repr=False)

    @property
    def grid(self) -> Grid:
        """The centres bucketed for :func:`transplant.implicit.kernel.evaluate_grids`."""
        if self._grid is None:
            self._grid = build_grid(self.centres, self.coef, self.support)
        return self._grid


def _normalise(normals: np.ndarray, where: str) -> np.ndarray:
    N = as_points(normals, f"normals of {where}")
    nrm = np.linalg.norm(N, axis=1)
    bad = nrm < 1e-12
    if np.any(bad):
        raise ValueError(
            f"normals of {where} hold {int(bad.sum())} zero-length vector(s) "
            f"(first at index {int(np.flatnonzero(bad)[0])}); for a scan drop those points "
            "or re-estimate normals; for a mesh these are vertices in no triangle or "
            "whose faces cancel: check it with transplant.geometry.mesh.check_target_mesh"
        )
    return N / nrm[:, None]


def _assemble(C: np.ndarray, s: float, reg: float):
    """Symmetric Hermite interpolation matrix of one level (BSR, 4x4 blocks).

    Unknowns per centre are ``(alpha_j, g_j)`` with ``beta_j = -s g_j``;
    constraint rows are ``f(c_i)`` and ``s grad f(c_i)``. With
    ``x = (c_i - c_j) / s`` the block is
    ``[[psi, -A x^T], [A x, -(B x x^T + A I)]]``, which is the Gram matrix of
    the point and derivative functionals and therefore symmetric positive
    definite for the positive definite Wendland kernel (Macêdo et al. 2011).
    """
    m = C.shape[0]
    pairs = cKDTree(C).query_pairs(s, output_type="ndarray")
    i = np.concatenate([np.arange(m), pairs[:, 0], pairs[:, 1]])
    j = np.concatenate([np.arange(m), pairs[:, 1], pairs[:, 0]])
    x = (C[i] - C[j]) / s
    t = np.sqrt(np.einsum("ij,ij->i", x, x))
    psi, A, B = wendland_c4(t)
    blk = np.empty((i.size, 4, 4))
    blk[:, 0, 0] = psi
    blk[:, 0, 1:] = -A[:, None] * x
    blk[:, 1:, 0] = A[:, None] * x
    blk[:, 1:, 1:] = -B[:, None, None] * x[:, :, None] * x[:, None, :]
    blk[:, 1:, 1:] -= A[:, None, None] * np.eye(3)
    # Tikhonov regularisation relative to the diagonal (3 and 56)
    blk[:m] += reg * np.diag([3.0, 56.0, 56.0, 56.0])
    diag_inv = np.linalg.inv(blk[:m])  # block-Jacobi preconditioner
    order = np.lexsort((j, i))
    i, j, blk = i[order], j[order], blk[order]
    indptr = np.searchsorted(i, np.arange(m + 1))
    M = sp.bsr_matrix((blk, j, indptr), shape=(4 * m, 4 * m)).tocsr()
    # M is symmetric, so its CSR arrays are also its CSC arrays
    M = sp.csc_matrix((M.data, M.indices, M.indptr), shape=M.shape)
    return M, diag_inv


def _solve_spd(M: sp.csc_matrix, rhs: np.ndarray, diag_inv: np.ndarray, solver: str):
    """Solve one level's SPD system ``M x = rhs``.

    ``'cholmod'``: supernodal sparse Cholesky. ``'cg'``: conjugate gradients
    preconditioned with the inverse 4x4 diagonal blocks ``diag_inv`` (m, 4, 4),
    to a relative residual of ``_CG_RTOL``. ``'auto'``: CG for systems with
    more than ``_CG_MIN`` centres, Cholesky below.
    """
    m = diag_inv.shape[0]
    if solver == "auto":
        solver = "cg" if m > _CG_MIN else "cholmod"
    if solver == "cg":
        from scipy.sparse.linalg import LinearOperator, cg

        def prec(r):
            return np.einsum("ijk,ik->ij", diag_inv, r.reshape(m, 4)).ravel()

        Mr = M.tocsr()
        x, info = cg(Mr, rhs, rtol=_CG_RTOL, maxiter=20 * int(np.sqrt(4 * m)) + 200,
                     M=LinearOperator(M.shape, prec, dtype=np.float64))
        if info != 0:
            raise RuntimeError(
                f"HRBF level with {m} centres: conjugate gradients did not converge "
                f"({info} iterations); use solver='cholmod' or raise regularization"
            )
        return x
    if _cholmod is not None:
        return _cholmod(M)(rhs)
    from scipy.sparse.linalg import splu  # pragma: no cover

    return splu(M).solve(rhs)  # pragma: no cover


class HRBF:
    """Hierarchical Hermite RBF implicit ``f_P`` of one point cloud.

    Build with :meth:`fit` (or :func:`fit_hrbf`); evaluate with
    :meth:`evaluate`, :meth:`value`, :meth:`gradient`. See the module
    docstring for the scheme and the behaviour away from the data.

    Attributes
    ----------
    points : (n, 3) float64
        The points fitted: the input after the voxel averaging of
        :meth:`fit` (kept for hole tests and the coverage term of the
        tracker).
    spacing : float
        Mean distance from one of :attr:`points` to its nearest neighbour.
    levels : list
        Internal per-level data (centres, coefficients, support).
    inside_out : float
        Share of the points just outside the data's convex hull at which the
        fit was negative before :meth:`fit`'s inside-out check (above 0.5
        the fit was flipped; NaN for a loaded model).

    Examples
    --------
    >>> rng = np.random.default_rng(7)
    >>> P = rng.normal(size=(2000, 3)); P /= np.linalg.norm(P, axis=1)[:, None]
    >>> f = HRBF.fit(P, P)
    >>> x = np.array([[0.0, 0.0, 1.05], [0.0, 0.0, 0.0]])
    >>> np.round(f.value(x)[:1], 2)
    array([0.05])
    """

    def __init__(self, points: np.ndarray, spacing: float, levels: list[_Level]):
        self.points = points
        self.spacing = float(spacing)
        self.levels = levels
        self.inside_out = float("nan")  # share found by the fit's inside-out check (nan: not checked)
        self._point_grid: PointGrid | None = None

    # ------------------------------------------------------------------ fit
    @classmethod
    @takes_settings(HrbfSettings)
    def fit(cls, points, normals, *, source: str | None = None, settings: HrbfSettings | None = None) -> "HRBF":
        """Fit the hierarchy to points with normals.

        Parameters
        ----------
        points : (n, 3) array_like
            Sample positions, n >= 2.
        normals : (n, 3) array_like
            Normals pointing to the outside (normalised here).
        source : str, optional
            Name of the input (a file path) used in error messages.
        settings : transplant.settings.HrbfSettings, optional
            Every option of the fit (default ``HrbfSettings()``): ``voxel``,
            the edge of the averaging grid as a fraction of the bounding-box
            diagonal. When the occupied voxels hold at least 2
            points on average, the points and normals in each voxel (split by
            normal side) are replaced by their mean
            (:func:`transplant.geometry.pointcloud.voxel_average`), so a dense scan
            costs what this resolution needs and its depth noise averages
            out; a scan about as sparse as the grid or sparser is fitted
            point by point, as with ``None`` or 0. Voxels narrower than 3
            times the depth noise leave biased means, so the edge then grows
            to that, up to 1/50 of the diagonal; the noise is estimated from
            the offsets of the input points along the normals of the nearest
            means of voxels twice the default width. The default (1/250 of
            the diagonal) lies well below the edge of a template of a few
            thousand vertices (about 1/50 of the diagonal). :attr:`points`
            holds the points fitted. The other fields:

            levels : int, optional
                Number of levels. Default: as many as needed so that the
                coarsest spacing is at least ``base_spacing``.
            base_spacing : float, optional
                Centre spacing ``h_0`` of the coarsest level. Default: half the
                bounding-box diagonal, so that the coarsest support
                ``support * h_0`` covers the region around the data.
            finest_spacing : float, optional
                Centre spacing of the finest level; coarser levels have spacing
                ``finest_spacing * ratio**k``. Default: four times the mean
                nearest-neighbour spacing of the input. Centres are a
                Poisson-disk sample (pairwise distance >= the level spacing,
                every point within one spacing of a centre), each level a sample
                of the next finer level's centres. For noisy scans use a coarser
                value (e.g. 6 spacings) together with regularisation.
            support : float
                Kernel support radius in units of the level spacing
                (``s_l = support * h_l``), > 1. About 4 is needed for ``f`` to
                stay within 10% of the signed distance up to 3 spacings (3 gives
                ~40% on a torus); the work grows like ``support**2``.
            regularization : float
                Relative Tikhonov term added to every level's diagonal
                (``lambda * diag(3, 56, 56, 56)`` per centre): ~1e-6 interpolates,
                0.1 - 1 smooths noisy data.
            ratio : float
                Spacing ratio between consecutive levels, > 1. 2 is markedly more
                accurate off the surface than 3 (each level then only corrects
                what its parent could resolve).
            solver : {'auto', 'cholmod', 'cg'}
                Linear solver of the per-level systems: sparse Cholesky
                (CHOLMOD), block-Jacobi preconditioned conjugate gradients to a
                relative residual of 1e-6, or ``'auto'`` (CG for levels with
                more than 2000 centres, whose factorisation fill grows
                superlinearly; Cholesky below).

        Returns
        -------
        HRBF
            Never inside out: a fit negative at most points just outside
            the data's convex hull (normals pointing into the body) is
            returned flipped, with a warning (:attr:`inside_out`).

        Raises
        ------
        ValueError
            On empty input, NaN/inf, mismatched shapes, zero normals, points
            that all coincide or lie at exactly duplicated positions only,
            or invalid parameters; the message names ``source``.
        RuntimeError
            If conjugate gradients do not converge on a level.
        """
        voxel = settings.voxel
        where = "the points" if source is None else str(source)
        _check_fit_options(settings.support, settings.ratio, settings.regularization, settings.solver, voxel)
        P, N, diag = _fit_input(points, normals, where)
        if voxel and P.shape[0] >= _AVERAGE_MIN * occupied_voxels(P, voxel * diag):
            P, N = _averaged(P, N, voxel, diag, where)
        if P.shape[0] < _FEW_POINTS:
            log.warning(
                "%s: only %d points to fit; a frame this sparse leaves most template vertices "
                "without data (the tracker prunes them) - check the scan",
                where, P.shape[0],
            )
        spacing = mean_spacing(P)
        spacings = _level_spacings(diag, spacing, settings.levels, settings.base_spacing, settings.finest_spacing, settings.ratio, where)
        out = _fit_levels(P, N, _nested_centres(P, spacings), spacings, settings.support, settings.regularization, settings.solver)
        return _outward(cls(P, spacing, out), where)

    def flipped(self) -> "HRBF":
        """The same surface with inside and outside exchanged: ``-f``.

        The fit is linear in the normals (the value constraints are zero),
        so this is exactly the fit to the negated normals.
        """
        levels = [_Level(lv.centres, -lv.coef, lv.support) for lv in self.levels]
        return type(self)(self.points, self.spacing, levels)

    # ------------------------------------------------------------- evaluate
    def evaluate(self, X, max_level: int | None = None) -> Evaluation:
        """Value and gradient of ``f`` at query points (one query per level).

        Parameters
        ----------
        X : (m, 3) array_like
        max_level : int, optional
            Evaluate only levels ``0..max_level`` (level 0 is the coarsest):
            a smoothed distance without the small-scale detail that the
            finer levels add. Negative values count from the finest level
            (``-1`` is every level, ``-2`` all but the finest). Default:
            every level.

        Returns
        -------
        Evaluation
            ``(value (m,), gradient (m, 3))``, a NamedTuple.

        Raises
        ------
        ValueError
            If ``X`` is not (m, 3) or ``max_level`` names no level.
        """
        X = np.ascontiguousarray(X, dtype=np.float64)
        if X.ndim != 2 or X.shape[1] != 3:
            raise ValueError(f"query points must have shape (m, 3), got {X.shape}")
        return _evaluate_levels(self._levels_upto(max_level), X)

    def _levels_upto(self, max_level: int | None) -> list:
        n = len(self.levels)
        if max_level is None:
            return self.levels
        m = int(max_level)
        if not -n <= m < n:
            raise ValueError(f"max_level={max_level} is outside [{-n}, {n}) for an HRBF with {n} levels")
        return self.levels[: (m % n) + 1]

    def value(self, X, max_level: int | None = None) -> np.ndarray:
        """``f(X)``, shape (m,); ``max_level`` as in :meth:`evaluate`."""
        return self.evaluate(X, max_level=max_level).value

    def gradient(self, X, max_level: int | None = None) -> np.ndarray:
        """``grad f(X)``, shape (m, 3); ``max_level`` as in :meth:`evaluate`."""
        return self.evaluate(X, max_level=max_level).gradient

    def nearest_point_distance(self, X) -> np.ndarray:
        """Distance from each query to the nearest input point, shape (m,).

        Exact (:class:`transplant.implicit.kernel.PointGrid`, cells of two mean
        spacings); NaN for non-finite queries.
        """
        if self._point_grid is None:
            self._point_grid = PointGrid(self.points, 2.0 * self.spacing)
        return self._point_grid.distance(X)

    # ------------------------------------------------------------------- io
    def save(self, path) -> None:
        """Write to ``path`` (.npz) atomically, creating its parent directory.

        Uses :func:`transplant.io.meshio.atomic_path` (temporary file in the
        destination directory, renamed onto ``path`` on success).
        """
        path = Path(path)
        arrays = {
            "format_version": np.array(_FORMAT_VERSION),
            "points": self.points,
            "spacing": np.array(self.spacing),
            "supports": np.array([lv.support for lv in self.levels]),
        }
        for k, lv in enumerate(self.levels):
            arrays[f"centres_{k}"] = lv.centres
            arrays[f"coef_{k}"] = lv.coef
        with atomic_path(path) as tmp, open(tmp, "wb") as fh:
            np.savez(fh, **arrays)

    @classmethod
    def load(cls, path) -> "HRBF":
        """Read a file written by :meth:`save`.

        Raises
        ------
        ValueError
            Naming the file, if it is missing, unreadable or not an HRBF file.
        """
        path = Path(path)
        try:
            with np.load(path, allow_pickle=False) as z:
                version = int(z["format_version"])
                if version != _FORMAT_VERSION:
                    raise ValueError(f"format version {version} != {_FORMAT_VERSION}")
                supports = z["supports"]
                levels = [
                    _Level(
                        np.ascontiguousarray(z[f"centres_{k}"], dtype=np.float64),
                        np.ascontiguousarray(z[f"coef_{k}"], dtype=np.float64),
                        float(supports[k]),
                    )
                    for k in range(supports.size)
                ]
                points = np.ascontiguousarray(z["points"], dtype=np.float64)
                spacing = float(z["spacing"])
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as exc:
            raise ValueError(
                f"cannot read HRBF file {str(path)!r}: {exc}; re-run the fit "
                "that produces it"
            ) from exc
        for k, lv in enumerate(levels):
            if lv.centres.ndim != 2 or lv.centres.shape[1] != 3 or lv.coef.shape != (
                lv.centres.shape[0],
                4,
            ):
                raise ValueError(
                    f"cannot read HRBF file {str(path)!r}: level {k} arrays have "
                    f"shapes {lv.centres.shape} and {lv.coef.shape}"
                )
        return cls(points, spacing, levels)


def _check_fit_options(support: float, ratio: float, regularization: float, solver: str, voxel: float | None) -> None:
    """Raise ``ValueError`` on an option of :meth:`HRBF.fit` outside its range."""
    if not support > 1.0:
        raise ValueError(f"support must be > 1 (in level spacings), got {support}")
    if not ratio > 1.0:
        raise ValueError(f"ratio must be > 1, got {ratio}")
    if not regularization >= 0.0:
        raise ValueError(f"regularization must be >= 0, got {regularization}")
    if solver not in {"auto", "cholmod", "cg"}:
        raise ValueError(f"solver must be 'auto', 'cholmod' or 'cg', got {solver!r}")
    if voxel is not None and not (np.isfinite(voxel) and 0.0 <= voxel < 1.0):
        raise ValueError(
            f"voxel must be a fraction of the bounding-box diagonal in [0, 1) or None, got {voxel}"
        )


def _fit_input(points, normals, where: str) -> tuple[np.ndarray, np.ndarray, float]:
    """Checked points (n, 3), unit normals (n, 3) and the points' bounding-box diagonal.

    Raises
    ------
    ValueError
        Bad shapes, fewer than 2 points, zero normals, or points that all coincide.
    """
    P = as_points(points, f"points of {where}")
    N = _normalise(normals, where)
    if N.shape != P.shape:
        raise ValueError(
            f"{where}: points {P.shape} and normals {N.shape} must have the same shape"
        )
    if P.shape[0] < 2:
        raise ValueError(f"{where} has {P.shape[0]} point(s); HRBF.fit needs at least 2")
    diag = float(np.linalg.norm(P.max(axis=0) - P.min(axis=0)))
    if not diag > 1e-12 * max(float(np.abs(P).max()), 1e-300):
        raise ValueError(
            f"all {P.shape[0]} points of {where} coincide (at {P[0].tolist()}); the scan holds "
            "no surface: remove the frame or fix the scanner export"
        )
    return P, N, diag


def _averaged(P: np.ndarray, N: np.ndarray, voxel: float, diag: float, where: str) -> tuple[np.ndarray, np.ndarray]:
    """Points (k, 3) and normals (k, 3) averaged in voxels of ``voxel * diag``, widened to 3 depth-noise sigmas.

    Voxels narrower than a few noise sigmas leave biased means: the noise is
    measured against the means of voxels twice as wide, and the edge grows to
    ``_NOISE_VOXELS`` sigmas (at most ``_VOXEL_MAX`` of the diagonal).
    """
    h = voxel * diag
    coarse = voxel_average(P, N, 2.0 * h)
    sigma = _depth_noise(P, coarse.points, coarse.normals)
    del coarse
    if _NOISE_VOXELS * sigma > 1.2 * h:
        h_noise = min(_NOISE_VOXELS * sigma, _VOXEL_MAX * diag)
        log.info("%s: depth noise %.3g; averaging in voxels of %.3g instead of %.3g", where, sigma, h_noise, h)
        h = h_noise
    avg = voxel_average(P, N, h)
    if avg.points.shape[0] < 2:
        raise ValueError(
            f"{where}: the averaging grid (voxel={voxel} of the diagonal) leaves "
            f"{avg.points.shape[0]} point; lower voxel"
        )
    return avg.points, avg.normals


def _level_spacings(diag: float, spacing: float, levels, base_spacing, finest_spacing, ratio: float, where: str) -> np.ndarray:
    """Centre spacings of the levels, coarse to fine, (levels,): anchored at the finest, the coarsest at least ``base_spacing``.

    Parameters
    ----------
    diag : float
        Bounding-box diagonal of the points (``base_spacing`` defaults to half of it).
    spacing : float
        Their mean nearest-neighbour spacing (``finest_spacing`` defaults to 4 of it).
    levels, base_spacing, finest_spacing, ratio, where
        As in :meth:`HRBF.fit`.

    Raises
    ------
    ValueError
        A non-positive spacing, fewer than 1 level, or only duplicated points
        (spacing 0) without ``finest_spacing``.
    """
    h0 = 0.5 * diag if base_spacing is None else float(base_spacing)
    if not (np.isfinite(h0) and h0 > 0):
        raise ValueError(f"base_spacing must be positive, got {h0}")
    if finest_spacing is None and not spacing > 0:
        raise ValueError(
            f"{where}: every point has an exact duplicate (mean nearest-neighbour "
            "distance 0), as in a triangle soup or a scan written twice; merge "
            "duplicate points (trimesh merge_vertices for a mesh) or keep the "
            "default voxel averaging"
        )
    hmin = spacing * 4.0 if finest_spacing is None else float(finest_spacing)
    if not (np.isfinite(hmin) and hmin > 0):
        raise ValueError(f"finest_spacing must be positive, got {hmin}")
    if levels is None:
        levels = 1 + max(0, int(np.ceil(np.log(h0 / hmin) / np.log(ratio) - 1e-9)))
    if levels < 1:
        raise ValueError(f"levels must be >= 1, got {levels}")
    if levels == 1:
        return np.array([h0])
    return hmin * ratio ** np.arange(levels - 1, -1, -1.0)


def _nested_centres(P: np.ndarray, spacings: np.ndarray) -> list[np.ndarray]:
    """Indices into ``P`` of every level's centres, nested Poisson-disk samples picked fine to coarse.

    Level ``l`` is a sample of level ``l + 1``'s centres, so every level's
    centres are finest centres.
    """
    levels = len(spacings)
    sel = [np.empty(0, dtype=np.int64)] * levels
    cand = np.arange(P.shape[0])
    for lev in range(levels - 1, -1, -1):
        cand = cand[poisson_disk_subsample(P[cand], spacings[lev])]
        sel[lev] = cand
    return sel


def _fit_levels(P, N, sel: list, spacings: np.ndarray, support: float, regularization: float, solver: str) -> list[_Level]:
    """The levels, coarse to fine, each fitted to what the coarser ones leave of the Hermite data at the finest centres.

    Parameters
    ----------
    P, N : (n, 3) float64
        Points and unit normals.
    sel : list of (m_l,) int64
        Centre indices per level (:func:`_nested_centres`).
    spacings : (levels,) float64
    support, regularization, solver
        As in :meth:`HRBF.fit`.
    """
    fine = sel[-1]
    Xf = P[fine]
    rv = np.zeros(fine.size)  # residual of the value constraint
    rg = N[fine].copy()  # residual of the gradient constraint
    out: list[_Level] = []
    for lev, h in enumerate(spacings):
        s = support * h
        pos = np.searchsorted(fine, sel[lev])
        C = Xf[pos]
        M, dinv = _assemble(C, s, regularization)
        rhs = np.empty((C.shape[0], 4))
        rhs[:, 0] = rv[pos]
        rhs[:, 1:] = s * rg[pos]
        sol = _solve_spd(M, rhs.ravel(), dinv, solver).reshape(-1, 4)
        coef = sol.copy()
        coef[:, 1:] *= -1.0  # b = -g (beta = s b)
        level = _Level(C, coef, s)
        out.append(level)
        if lev + 1 < len(spacings):
            df, dg = _evaluate_levels([level], Xf)
            rv -= df
            rg -= dg
    return out


def _outward(model: HRBF, where: str) -> HRBF:
    """``model``, or its flip when it is inside out; the share found is kept as ``model.inside_out``.

    The check of :func:`transplant.implicit.sdf.inside_out_share`: a fit whose
    value is negative at more than half of the points just outside the
    convex hull of its data had normals pointing into the body (an
    inverted normal file, an inward-wound mesh); its sign is flipped with
    a warning naming the input, so no inside-out distance leaves the fit.
    """
    from transplant.implicit.sdf import inside_out_share

    share = inside_out_share(model)
    if share > 0.5:
        log.warning(
            "%s: the fitted distance was inside out (negative at %.0f%% of the points just outside the data's "
            "convex hull: its normals point into the body); using it with its sign flipped",
            where, 100.0 * share,
        )
        model = model.flipped()
    model.inside_out = share
    return model


def _depth_noise(P: np.ndarray, C: np.ndarray, CN: np.ndarray) -> float:
    """Robust sigma of the offsets of input points ``P`` along the normal of their nearest averaged point.

    An evenly strided subset of at most ``_NOISE_SAMPLES`` points is used;
    ``1.4826 * median |(p - c) . n_c|`` is the standard deviation for
    Gaussian depth noise.
    """
    sub = P[:: max(1, P.shape[0] // _NOISE_SAMPLES)]
    _, j = cKDTree(C).query(sub, workers=-1)
    return 1.4826 * float(np.median(np.abs(np.einsum("ij,ij->i", sub - C[j], CN[j]))))


def fit_hrbf(points, normals, **kwargs) -> HRBF:
    """One-line convenience for :meth:`HRBF.fit`."""
    return HRBF.fit(points, normals, **kwargs)


def _evaluate_levels(levels: list[_Level], X: np.ndarray) -> Evaluation:
    """Sum of the levels' values and gradients at ``X`` (m, 3).

    The compiled kernel :func:`transplant.implicit.kernel.evaluate_grids` visits,
    per query and level, only the centres within the kernel support.
    """
    return Evaluation(*evaluate_grids([lv.grid for lv in levels], X))
