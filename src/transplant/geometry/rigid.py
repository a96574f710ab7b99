"""Similarity transforms: a rotation, a uniform scale and a translation.

:class:`Similarity` applies one; :func:`fit_similarity` (weighted Kabsch /
Umeyama [1]_) fits one to correspondences; :func:`similarity_from_matrix`
checks a 4x4 matrix and reads it as one. The automatic rigid pre-alignment
of the registration (hypotheses and trimmed ICP) is
:mod:`transplant.registration.prealign`.

References
----------
.. [1] S. Umeyama, "Least-squares estimation of transformation parameters
   between two point patterns", IEEE TPAMI 13(4), 1991.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

__all__ = [
    "Similarity",
    "fit_similarity",
    "apply_transform",
]


class Similarity(NamedTuple):
    """A similarity ``x -> scale * R x + t``.

    Attributes
    ----------
    rotation : (3, 3) float64
        Proper rotation (``det = +1``).
    scale : float
        Positive uniform scale.
    translation : (3,) float64
    """

    rotation: np.ndarray
    scale: float
    translation: np.ndarray

    @property
    def matrix(self) -> np.ndarray:
        """The 4x4 homogeneous matrix, (4, 4) float64."""
        T = np.eye(4)
        T[:3, :3] = self.scale * self.rotation
        T[:3, 3] = self.translation
        return T

    def apply(self, X: np.ndarray) -> np.ndarray:
        """Transform points ``X`` (m, 3) -> (m, 3)."""
        return self.scale * (np.asarray(X, dtype=np.float64) @ self.rotation.T) + self.translation


def _as_points(X, name: str, min_points: int = 1) -> np.ndarray:
    X = np.ascontiguousarray(X, dtype=np.float64)
    if X.ndim != 2 or X.shape[1] != 3:
        raise ValueError(f"{name} must have shape (n, 3), got {X.shape}")
    if X.shape[0] < min_points:
        raise ValueError(f"{name} has {X.shape[0]} points; pass at least {min_points}")
    if not np.isfinite(X).all():
        raise ValueError(f"{name} holds NaN or infinite coordinates; remove those rows first")
    return X


def fit_similarity(A, B, weights=None, scale: bool = True) -> Similarity:
    """Weighted least-squares similarity (or rigid motion) mapping ``A`` onto ``B``.

    Minimises ``sum_i w_i || s R a_i + t - b_i ||^2`` over proper rotations
    ``R``, scales ``s > 0`` (fixed to 1 when ``scale=False``) and translations
    ``t`` in closed form (Umeyama 1991; Kabsch when ``scale=False``).

    Parameters
    ----------
    A, B : (n, 3) array_like
        Corresponding points, ``n >= 3`` with non-zero weight.
    weights : (n,) array_like, optional
        Non-negative weights; default all 1.
    scale : bool
        Estimate the uniform scale; ``False`` gives a rigid motion.

    Returns
    -------
    Similarity

    Raises
    ------
    ValueError
        On mismatched shapes, non-finite input, negative weights, fewer than
        three weighted points, or a degenerate (collinear, coincident) ``A``.

    References
    ----------
    Umeyama 1991, Eqs. 40-42.

    Examples
    --------
    >>> rng = np.random.default_rng(7)
    >>> A = rng.normal(size=(10, 3))
    >>> S = fit_similarity(A, 2.0 * A + [1.0, 0.0, 0.0])
    >>> round(S.scale, 6), np.allclose(S.rotation, np.eye(3))
    (2.0, True)
    """
    A = _as_points(A, "A", 3)
    B = _as_points(B, "B", 3)
    if A.shape != B.shape:
        raise ValueError(f"A {A.shape} and B {B.shape} must have the same shape")
    if weights is None:
        w = np.ones(len(A))
    else:
        w = np.asarray(weights, dtype=np.float64).ravel()
        if w.shape != (len(A),):
            raise ValueError(f"weights must have shape ({len(A)},), got {w.shape}")
        if not np.isfinite(w).all() or (w < 0).any():
            raise ValueError("weights must be finite and non-negative")
    if np.count_nonzero(w) < 3:
        raise ValueError(f"fit_similarity needs >= 3 points with positive weight, got {np.count_nonzero(w)}")
    w = w / w.sum()
    ca = w @ A
    cb = w @ B
    A0 = A - ca
    B0 = B - cb
    var_a = float(w @ np.einsum("ij,ij->i", A0, A0))
    Sigma = (B0 * w[:, None]).T @ A0  # cross-covariance, (3, 3)
    U, d, Vt = np.linalg.svd(Sigma)
    if var_a <= 1e-300 or d[1] <= 1e-12 * max(d[0], 1e-300):
        raise ValueError(
            "fit_similarity: the weighted source points are coincident or collinear; "
            "the rotation is undetermined - pass points that span a plane"
        )
    D = np.ones(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        D[2] = -1.0
    R = (U * D) @ Vt
    s = float(d @ D / var_a) if scale else 1.0
    if s <= 0:
        raise ValueError("fit_similarity: negative scale estimate (reflected data); check the correspondences")
    t = cb - s * (R @ ca)
    return Similarity(R, s, t)


def apply_transform(T, X) -> np.ndarray:
    """Apply a 4x4 affine matrix ``T`` to points ``X`` (m, 3) -> (m, 3)."""
    T = np.asarray(T, dtype=np.float64)
    return np.asarray(X, dtype=np.float64) @ T[:3, :3].T + T[:3, 3]


def similarity_from_matrix(T) -> Similarity:
    """Validate a 4x4 similarity matrix and split it into its parts.

    Parameters
    ----------
    T : (4, 4) array_like
        ``[[s R, t], [0, 0, 0, 1]]`` with ``R`` a proper rotation, ``s > 0``.

    Returns
    -------
    Similarity

    Raises
    ------
    ValueError
        Wrong shape, NaN or infinite entries, a last row other than
        ``[0, 0, 0, 1]``, a singular or reflecting 3x3 part, or shear /
        anisotropic scale.
    """
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"transform must be a 4x4 matrix, got shape {T.shape}")
    if not np.isfinite(T).all():
        raise ValueError("transform holds NaN or infinite entries")
    if not np.allclose(T[3], [0.0, 0.0, 0.0, 1.0], atol=1e-9):
        raise ValueError(f"transform's last row must be [0, 0, 0, 1], got {T[3].tolist()}")
    M = T[:3, :3]
    det = np.linalg.det(M)
    if det <= 0:
        raise ValueError(
            f"transform's 3x3 part has determinant {det:.3g} <= 0 (a reflection or singular); "
            "pass a proper similarity (scale * rotation)"
        )
    s = det ** (1.0 / 3.0)
    R = M / s
    err = np.abs(R.T @ R - np.eye(3)).max()
    if err > 1e-4:
        raise ValueError(
            f"transform's 3x3 part is not a scaled rotation (|R^T R - I| = {err:.2g}); "
            "pass a similarity without shear or anisotropic scale"
        )
    U, _, Vt = np.linalg.svd(R)
    return Similarity(U @ Vt, float(s), T[:3, 3].copy())
